"""Reading a user's captures: point clouds, depth images, cameras, masks.

Readers return plain numpy arrays in the file's own units; `capture.py`
turns one input file (plus flags or a sidecar JSON) into camera-frame points
in metres. Every problem with an input raises `InputError`, whose message is
one line naming the input and what is wrong with it.

  capture = jaxsc.io.load_capture("scan.ply")        # or a depth image
  result = jaxsc.load_model("trinary").complete_many([capture])[0]

`load_capture` (`capture.load_capture`) is imported on first use.
"""

# Public name -> defining module, imported on first attribute access.
_LAZY = {"load_capture": "jaxsc.io.capture", "Capture": "jaxsc.io.capture",
         "InputError": "jaxsc.io.errors"}
__all__ = list(_LAZY)


def __getattr__(name: str):
  if name in _LAZY:
    import importlib

    value = getattr(importlib.import_module(_LAZY[name]), name)
    globals()[name] = value
    return value
  raise AttributeError(f"module 'jaxsc.io' has no attribute {name!r}")


def __dir__():
  return sorted(set(globals()) | set(_LAZY))
