"""What every pipeline does to its stream of frames, below the algorithms: :mod:`~waterseg.stream.health`
(frames no pipeline should trust: black, white, flat, frozen) and :mod:`~waterseg.stream.ahead` (frames
handed to a pipeline before its step, and the network run ahead on them).

It imports only :mod:`waterseg.types` (and numpy, OpenCV); the stereo, LiDAR and mono algorithms and the
pipeline specs import it.

Layer: building blocks. It imports from its own layer and the ones below (core); never from above
(tests/test_architecture.py's LAYERS)."""
