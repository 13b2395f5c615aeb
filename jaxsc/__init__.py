"""jaxsc: single-view shape completion with uncertain regions, in JAX.

  import jaxsc
  model = jaxsc.load_model("trinary")
  result = model.complete(points=cloud_in_camera_frame)

`import jaxsc` stays cheap: the API (and JAX with it) loads on first use.
"""

__version__ = "0.1.0"

# Public name -> defining module, imported on first attribute access.
_LAZY = {"load_model": "jaxsc.completion.model",
         "Model": "jaxsc.completion.model",
         "CompletionResult": "jaxsc.completion.result"}
__all__ = ["__version__", *_LAZY]


def __getattr__(name: str):
  if name in _LAZY:
    import importlib

    value = getattr(importlib.import_module(_LAZY[name]), name)
    globals()[name] = value
    return value
  raise AttributeError(f"module 'jaxsc' has no attribute {name!r}")


def __dir__():
  return sorted(set(globals()) | set(_LAZY))
