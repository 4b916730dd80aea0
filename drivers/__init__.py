"""Hardware drivers and their stand-ins: the Kawasaki arm, the IDS camera and the digital twin."""
