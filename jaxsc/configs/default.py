"""Defaults every training config imports: the paper's binary grid32 model.

Not meant to be trained as is (it needs a dataset directory); the configs
beside it override it. Every key a run reads is here, with its meaning, so a
misspelt key in another config or on the command line fails at start.

Usage from another config file (in this package or anywhere else):

  from jaxsc.configs import default

  def get_config(arg=None):
    config = default.get_config()
    config.model.num_classes = 3
    return config
"""

import ml_collections


def parse_arg(arg: str | None, **defaults):
  """`"a=1,b=x"` over `defaults`, typed like the defaults (big_vision style).

  Lets a command pick a variant: `--config=cpu_binary.py:batch_size=16`.
  """
  values = dict(defaults)
  for item in filter(None, (arg or "").split(",")):
    name, _, text = item.partition("=")
    if name not in defaults:
      raise ValueError(f"unknown config argument {name!r}; known: "
                       f"{sorted(defaults)}")
    kind = type(defaults[name])
    values[name] = (text.lower() in ("1", "true", "yes") if kind is bool
                    else kind(text))
  return ml_collections.ConfigDict(values)


def get_config(arg=None):
  """The shared defaults (see module docstring)."""
  del arg
  config = ml_collections.ConfigDict()
  # Seeds initialisation, the data order and every step's key.
  config.seed = 0
  # Devices of the data mesh; None uses all of them.
  config.num_devices = ml_collections.config_dict.placeholder(int)

  # Read by jaxsc.models.factory.make_model.
  config.model = ml_collections.ConfigDict()
  config.model.arch = "conv_onet_grid"
  config.model.num_classes = 1       # 1 binary, 3 free/occupied/uncertain
  config.model.padding = 1.5         # cube [-1.25, 1.25]^3 (CONVENTIONS)
  config.model.grid_resolution = 32
  config.model.plane_resolution = 64
  config.model.decoder = "mugs"      # the paper's decoder
  config.model.sizes = ml_collections.ConfigDict()  # layer-size overrides

  config.data = ml_collections.ConfigDict()
  config.data.source = "views"       # "views" on disk, or "synthetic"
  config.data.directory = ""         # dataset root (`jaxsc data --output`)
  # More datasets whose training splits join `directory`'s (comma-separated;
  # validation stays on `directory`): more objects, or the user's meshes.
  config.data.extra_directories = ""
  config.data.protocol = "novel_view"  # or "novel_instance"
  config.data.num_points = 3000      # input points per view (padded)
  config.data.num_queries = 2048     # training query points per view
  # Query distributions, comma-separated: "uniform" (the paper's configs)
  # and/or "surface" (near-surface samples).
  config.data.query_kinds = "uniform"
  # Share of each view's queries drawn inside the object's handle (0: all
  # drawn alike, as the paper); a handle's thin section gets few.
  config.data.handle_queries = 0.0
  # Stretch each training view along the up axis by exp(u), u ~ U(-x, x)
  # (0: as rendered), for height / diameter ratios beyond the dataset's.
  config.data.stretch = 0.0
  config.data.augment = True         # Algorithm 1's noise (train and val)
  config.data.read_threads = 2       # grain reading threads
  config.data.num_workers = 0        # grain worker processes; 0 in-process
  config.data.synthetic_shapes = 8   # distinct shapes, for "synthetic"

  config.train = ml_collections.ConfigDict()
  config.train.batch_size = 32       # global, over all devices and hosts
  config.train.num_steps = 100_000
  # AdamW as the official code: 1e-4 at batch 32, scaled linearly with the
  # batch (3.125e-6 per sample), decay on >= 2-D weights only.
  config.train.learning_rate = 1e-4
  config.train.lr_reference_batch = 32
  config.train.scale_lr = True
  # "constant" (the paper's) or "cosine": linear warm-up over
  # `warmup_steps`, then a cosine decay to 2 % of the rate at `num_steps`,
  # which makes short CPU runs go further.
  config.train.schedule = "constant"
  config.train.warmup_steps = 0
  config.train.weight_decay = 0.01
  config.train.b1 = 0.9
  config.train.b2 = 0.999
  config.train.eps = 1e-8
  # Run each batch as this many equal parts and average their gradients:
  # the same update in less memory (the grid32 model at batch 32 needs
  # about 4 parts to fit 24 GB of CPU RAM).
  config.train.microbatches = 1
  # Decay of an exponential moving average of the weights, kept beside
  # them; validation and the exported models then use the average. 0 keeps
  # none (the paper's); e.g. 0.999 averages over about the last 1,000 steps.
  config.train.ema_decay = 0.0
  config.train.log_every = 50        # steps between train-metric logs
  config.train.checkpoint_every = 1000
  config.train.keep_checkpoints = 2  # latest ones kept for resuming
  # Start from a trained model instead of random weights: a committed
  # model's name ("trinary", "binary", ...) or an exported `.npz` (a run's
  # model_best.npz). Its model config must be `config.model`'s. Only a new
  # run reads it; a resumed run continues from its checkpoint.
  config.train.init_from = ""
  # With init_from: leave the decoder's output layer freshly initialised and
  # load everything else, so that a model with another head (a binary one
  # from a trinary one's features) can start from it; model.num_classes
  # may then differ from the file's.
  config.train.init_new_head = False
  # Pretrained box flow (realnvp.py's model_best.npz), for the VAE only.
  config.train.flow_params = ""
  # Largest shift of each box corner coordinate when pretraining the flow
  # (official bbox jitter), net-frame units.
  config.train.box_jitter = 0.1
  # The voxel baselines' reconstruction targets: "nearest" gives every voxel
  # the label of its nearest query (the official way; brute force, seconds
  # a step on a CPU); "queries" scores each query against the logit of the
  # voxel holding it, the same objective in expectation at O(queries).
  config.train.voxel_targets = "nearest"

  config.eval = ml_collections.ConfigDict()
  config.eval.every = 2000           # steps between validations; 0 never
  config.eval.num_views = 100        # validation views; 0 all
  config.eval.batch_size = 8
  config.eval.num_queries = 8192     # query points per validation view
  config.eval.threshold = 0.5        # tau of the occupied class (paper)
  config.eval.uncertain_threshold = 0.5  # tau of p_uncertain (trinary)
  # Validations without a better F1 before stopping; 0 never stops early.
  config.eval.early_stopping_patience = 0
  return config
