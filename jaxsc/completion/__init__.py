"""jaxsc.completion: a model and a capture in, meshes and regions out.

  model        load_model, Model: settings, complete, complete_many
  settings     Settings (resolved, validated options), grid constants
  methods      the method registry: one `Method` per method; RegionFields
  prepare      a capture made ready for the network (as training does)
  preprocess   cleanup of real clouds (crop, plane, clusters, outliers)
  grids        encode and both region fields on dense / multires grids,
               region_meshes
  result       CompletionResult: meshes, labels, fields, result.json;
               save, load, query
  lookup       labels.npz, uncertain_points.ply, point queries
  grasps       CompletionResult.grasps: grasps in the output frame,
               grasps.json
  preview      preview.png of a result
  viewer       a result's scene on a viser server, thresholds live
               (`jaxsc view`; the optional extra jaxsc[view])

The names below are the package's public API; everything else is imported
from its module.
"""

# Public name -> defining module, imported on first use, so that importing
# one module of the package (the CLI reads `methods` for its flags) does not
# load them all.
_LAZY = {"CompletionResult": "jaxsc.completion.result",
         "Model": "jaxsc.completion.model",
         "Settings": "jaxsc.completion.settings",
         "default_batch_size": "jaxsc.completion.model",
         "load_model": "jaxsc.completion.model",
         "model_path": "jaxsc.completion.model",
         "read_metadata": "jaxsc.completion.model",
         "region_meshes": "jaxsc.completion.grids"}
__all__ = sorted(_LAZY)


def __getattr__(name: str):
  if name in _LAZY:
    import importlib

    value = getattr(importlib.import_module(_LAZY[name]), name)
    globals()[name] = value
    return value
  raise AttributeError(f"module 'jaxsc.completion' has no attribute "
                       f"{name!r}")


def __dir__():
  return sorted(set(globals()) | set(_LAZY))
