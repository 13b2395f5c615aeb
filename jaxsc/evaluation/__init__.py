"""jaxsc.evaluation: scoring predictions against ground truth.

  metrics      IoU / precision / recall / F1, Chamfer-L1, GCR / GMR / GER
               (numpy only: no flax, grain or orbax)
  report       summary tables (markdown, JSON) and CSV rows
  views        a model on a dataset split's views: per-view rows
  thresholds   IoU over a grid of (tau, tau_u), the sweep's plot and CSV
  sweeps       tuning a model's thresholds on a split, stored with it
"""
