# The SAD architecture scaled down so a CPU forward + planning takes well under a second:
# same modules, neurons, wiring and time axes; fewer channels, smaller images and BEV grid.
name: tiny
time_receptive_field: 3
n_future_frames: 6
input_egopose: true
bn_momentum: 0.05
image:
  final_dim: [96, 192]
  resize_scale: 0.12
  top_crop: 12
lift:
  x_bound: [-24.0, 24.0, 1.0]
  y_bound: [-24.0, 24.0, 1.0]
  z_bound: [-10.0, 10.0, 20.0]
  d_bound: [2.0, 34.0, 2.0]
  discount: 0.5
encoder:
  out_channels: 32
  repeat_t: 4
  stem_dims: [8, 16, 32, 64]
  mlp_ratio: 2
  head_hidden: 16
  aspp_rates: [2, 4, 6]
distribution:
  latent_dim: 8
  min_log_sigma: -5.0
  max_log_sigma: 5.0
future:
  hidden: 48
  mixture: true
decoder:
  widths: [16, 32, 64]
  vehicle_classes: 2
  hdmap_elements: 2
planning:
  enabled: true
  sample_num: 1800
  gru_state_size: 24
  commands: [LEFT, FORWARD, RIGHT]
  cost: {safety: 1.0, lambda: 1.0, headway: 1.0, lrdivider: 10.0, comfort: 0.1, progress: 0.5, volume: 100.0, rule: 5.0}
  ego_length: 4.084
  ego_width: 1.85
  # Deviations from the official head (see MODEL_CARD.md): the SGRU refines the selected
  # candidate residually, and the selection adds 100 x the distance (m, per point) to the
  # constant-turn-rate extrapolation of the past ego motion (100 = the volume term's weight).
  residual_refine: true
  ego_prior_weight: 100.0
  ego_prior: ctrv
