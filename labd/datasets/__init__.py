"""Training datasets: one HDF5 file (`labd.dataset/1`) of trials on the 4 ms grid.

`format` is the file's contract, `writer` writes it, `reader` and `info` read it back, `synth`
fills it from the twin's liquid truth, and `generate` makes acquisition campaigns' recipes.
"""
