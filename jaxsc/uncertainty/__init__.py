"""jaxsc.uncertainty: uncertain regions from query functions and arrays.

  measures     logit, sample moments, entropies, mutual information
  transforms   value_and_grad_norm, mean_and_variance, class_vs_rest
  rules        gradient_rule, trinary_rule, variance_rule, masked_field
  thresholds   sweep_thresholds: tau and tau_u for maximum IoU
"""
