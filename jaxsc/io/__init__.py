"""Reading a user's captures: point clouds, depth images, cameras, masks.

Readers return plain numpy arrays in the file's own units; `capture.py`
turns one input file (plus flags or a sidecar JSON) into camera-frame points
in metres. Every problem with an input raises `InputError`, whose message is
one line naming the input and what is wrong with it.
"""
