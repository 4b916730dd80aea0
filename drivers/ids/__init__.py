"""Cameras behind one async frame-source interface: IDS peak, a recording played back, and the
digital twin's synthetic camera. `open_source(config)` builds the one the config names."""
