"""The experiment configuration: one gin-configurable dataclass, and how scripts load it."""
import dataclasses
import os
from typing import Optional, Tuple

import gin

import internal
from internal.config import gin_setup
from internal.core.errors import ConfigError

# jax.default_matmul_precision values offered for float32 matrix products.
MATMUL_PRECISIONS = ('default', 'high', 'highest')


@gin.configurable
@dataclasses.dataclass
class Config:
  """Every experiment setting outside the model's own (those live on MipNerfModel / NerfModel /
  MLP)."""
  # Model.
  model: str = 'mipnerf'  # 'mipnerf' (MipNerfModel) or 'nerf' (NerfModel, separate coarse/fine).
  # Data.
  dataset_loader: str = 'blender'  # Which loader reads `data_dir`: 'blender' (NeRF-synthetic
  #   transforms_*.json), 'dtu' (a Rectified scan folder) or 'llff' (poses_bounds.npy, NDC rays).
  data_dir: Optional[str] = None  # Scene folder.
  synthetic_scene: Optional[str] = None  # If set and data_dir is empty, generate this scene there.
  synthetic_res: int = 64  # Image size of a generated scene.
  factor: int = 1  # Integer image downsampling factor.
  white_background: bool = True  # Composite RGBA images (and renders) over white.
  num_train_views: Optional[int] = None  # Few-shot: use the first n ids of the split (None: all).
  train_ids: Optional[Tuple[int, ...]] = None  # Override the split file's training ids.
  test_ids: Optional[Tuple[int, ...]] = None  # Override the test ids (DTU, LLFF).
  num_test_views: Optional[int] = None  # Override the split file's number of test views.
  dtu_scan: Optional[int] = None  # DTU scan number (data_dir is the Rectified folder).
  dtu_mask_dir: Optional[str] = None  # DTU object masks (idrmasks) for object metrics.
  dtu_light: str = '3'  # DTU light condition ('0'..'6' or 'max').
  dtu_resize_mode: str = 'area'  # 'area' (correct) or 'released' (the release's bilinear resize).
  llff_hold: Optional[int] = None  # LLFF: every n-th image is a test view (None: splits.json, 8).
  batching: str = 'single_image'  # 'single_image' (each batch from one image) or 'all_images'.
  batch_size: int = 4096  # Rays per train step (global, across devices).
  grad_accum_steps: int = 1  # Micro-batches per step (gradient accumulation): peak memory of
  #   batch_size / grad_accum_steps rays, the same update (equal ray weights).
  precrop_steps: int = 0  # NeRF: the first n steps draw rays only from a centre crop of each image.
  precrop_fraction: float = 0.5  # Side of that crop as a fraction of the image side (NeRF: 0.5).
  render_chunk_size: Optional[int] = None  # Rays per forward pass when rendering full images;
  #   None: sized by the device's memory (render_utils.chunk_size; 4096 on the CPU).
  matmul_precision: str = 'default'  # Float32 matrix products in training, evaluation and
  #   rendering: 'default' (the backend's: TF32 on NVIDIA GPUs from Ampere on, what the release
  #   ran with on its A40s), 'high' (three bfloat16 passes on GPUs, near float32) or 'highest'
  #   (full float32). CPUs always compute full float32. See docs/release_differences.md.
  # Optimization.
  max_steps: int = 44000  # Train steps; steps count from 1.
  max_train_seconds: Optional[float] = None  # Stop (and checkpoint) after this wall time of
  #   training, counted from the end of the first (compiling) step; None: run to max_steps.
  clock_sync_every: int = 10  # With a time budget or timed evaluations, the clock waits for the
  #   device every n steps (1: every step, which stalls a GPU's queue); in between it reads the
  #   time the host dispatched the step, ahead of the device by the steps still in flight.
  schedule_clock: str = 'steps'  # What the learning rate, frequency mask and RegNeRF anneals
  #   follow: 'steps' (training ends at max_steps), or 'seconds' (the position a max_steps
  #   schedule would reach at the same fraction of max_train_seconds, which it needs; training
  #   ends at the budget however many steps that takes, so an equal-time comparison ends every
  #   schedule at the budget).
  lr_schedule: str = 'log_linear'  # 'log_linear' (mip-NeRF: lr_init -> lr_final over max_steps)
  #   or 'exponential' (NeRF: lr_init * lr_decay_rate^(step / lr_decay_steps)).
  lr_decay_rate: float = 0.1  # 'exponential': factor per lr_decay_steps steps.
  lr_decay_steps: int = 500000  # 'exponential': steps over which the rate falls by lr_decay_rate.
  lr_init: float = 2e-3  # Learning rate at step 0 (before warm-up scaling).
  lr_final: float = 2e-5  # Learning rate at max_steps.
  lr_delay_steps: int = 512  # Warm-up length.
  lr_delay_mult: float = 0.01  # Warm-up multiplier at step 0.
  adam_beta1: float = 0.9  # Decay of Adam's running mean of the gradients (the step's direction):
  #   0.9 averages about the last 1 / (1 - 0.9) = 10 steps (the release's value).
  adam_beta2: float = 0.999  # Decay of Adam's running mean of the squared gradients, whose root
  #   divides each parameter's step: 0.999 averages about the last 1000 steps (the release's value).
  adam_eps: float = 1e-8  # Added to that root in Adam's denominator, so that parameters with
  #   near-zero gradients take bounded steps (the release's value).
  grad_max_val: float = 0.1  # Clip every gradient entry to [-v, v] first (0 disables).
  grad_max_norm: float = 0.1  # Then clip the global gradient norm (0 disables).
  skip_nonfinite_updates: bool = True  # Drop (and count) updates whose clipped gradient or new
  #   parameters / Adam state are not finite; False reproduces the release, where one NaN in the
  #   gradient poisons the parameters (+-inf entries are clipped to +-grad_max_val either way).
  coarse_loss_mult: float = 0.1  # Weight of the coarse level's colour (and depth TV) loss.
  color_loss_reduction: str = 'sum_channels'  # 'sum_channels' (the JAX release: summed over the
  #   3 channels, 3x the per-channel MSE; the paper configs' weights and clips are tuned to it) or
  #   'mean' (per-channel MSE, the PyTorch NeRF code). Logged PSNRs are per channel either way.
  # FreeNeRF frequency regularization.
  freq_reg: bool = True  # False: all-ones masks (plain mip-NeRF).
  freq_reg_mode: str = 'paper'  # 'paper', 'release_jax', 'release_torch', 'fixed' or
  #   'windowed_cosine' (see freq_reg.py).
  freq_reg_end_ratio: Optional[float] = 0.9  # T_reg as a fraction of max_steps...
  freq_reg_end_steps: Optional[int] = None  # ... or in steps (set the ratio to None).
  freq_reg_fixed_ratio: Optional[float] = None  # Visible fraction for mode 'fixed'.
  # FreeNeRF occlusion regularization (on the last level's outputs).
  occ_reg_mult: float = 0.01  # Weight of L_occ (0 disables).
  occ_reg_range: int = 10  # M: samples nearest the camera that are penalized.
  occ_wb_prior: bool = False  # DTU's black/white background prior.
  occ_wb_range: int = 15  # Samples the background prior looks at.
  # mip-NeRF 360's distortion loss (an ablation; on the last level, t normalized to [0, 1] per ray).
  distortion_mult: float = 0.0  # Weight of the distortion loss (0 disables).
  # RegNeRF: depth smoothness on patches of random unobserved poses, and sample-space annealing.
  depth_tv_mult: float = 0.0  # Weight of the depth smoothness loss at step 0 (0 disables it).
  depth_tv_mult_final: Optional[float] = None  # Weight from depth_tv_anneal_steps on (log-linear
  #   from depth_tv_mult); None keeps depth_tv_mult throughout.
  depth_tv_anneal_steps: int = 0  # Length of that (linear) anneal in steps (RegNeRF: 512).
  depth_tv_type: str = 'l2'  # 'l2' (squared neighbour differences) or 'l1' (absolute).
  depth_tv_acc_weight: Optional[float] = 1.0  # Each pixel's TV term is multiplied by its
  #   stop-gradient opacity times this (the release's depth_tvnorm_mask_weight: 1 for DTU, left
  #   at 0, which zeroes the loss, in its LLFF configs); None: no weighting.
  patch_size: int = 8  # Side of the square pixel patches rendered from random poses.
  patch_batch_size: int = 64  # Patches per train step (each patch_size^2 rays).
  random_pose_pool_size: int = 10000  # Random poses drawn once on the host (seeded by seed).
  anneal_near_far_steps: int = 0  # Sample-space annealing length N in steps (0 disables; RegNeRF
  #   DTU 256, LLFF 512): train rays use the fraction f + (1 - f) min(step / N, 1) of [near, far]
  #   (the release's rule), shrunk towards anneal_near_far_mid.
  anneal_near_far_fraction: float = 0.5  # f: the fraction of [near, far] kept at the start.
  anneal_near_far_mid: float = 0.5  # The point near + mid (far - near) the range shrinks towards
  #   (RegNeRF: 0.5 for DTU, 1.0, the far end, for LLFF).
  # Evaluation (eval.py, and train.py's timed evaluations).
  eval_at_train_seconds: Optional[Tuple[float, ...]] = None  # train.py checkpoints and scores the
  #   test views when training time passes each of these seconds (clock paused while scoring).
  eval_factor: int = 1  # Test views scored at 1 / eval_factor of the training resolution (h, w
  #   and focal divided, images block-averaged): cheap scoring of long runs at many times.
  compute_lpips: bool = True  # Score LPIPS (VGG16, v0.1 lins) and the Average error per test view.
  lpips_input_range: str = 'standard'  # 'standard' (images -> [-1, 1]) or 'released' ([0, 1]).
  ssim_window: str = 'uniform'  # SSIM window: 'uniform' 7x7 (the release) or 'gaussian' (mip-NeRF).
  pseudo_depth_dir: Optional[str] = None  # An all-views run evaluated on the same test views:
  #   its depths are the pseudo ground truth of the pseudo_depth_* errors (the supplement's A.2).
  method_name: Optional[str] = None  # Method label in metrics.json (None: freenerf or mipnerf).
  # Bookkeeping.
  seed: int = 0  # Seeds parameters, batches and per-step keys.
  checkpoint_dir: Optional[str] = None  # Where checkpoints, logs and the resolved config go.
  checkpoint_every: int = 1000  # Steps between checkpoints.
  print_every: int = 100  # Steps between fetching stats from the device (and logging them).
  visualize_every: int = 5000  # Steps between test renders in TensorBoard (0 disables).
  max_checkpoints: int = 3  # Checkpoints kept.
  debug_disable_jit: bool = False  # Run the train step eagerly (debugging).
  max_consecutive_skipped_updates: int = 100  # train.py stops with an error after this many
  #   updates in a row were skipped as non-finite (degenerate cameras, a diverging learning rate).


def _first_line(error):
  lines = [line.strip() for line in str(error).splitlines() if line.strip()]
  return ' / '.join(lines[:3]) if lines else type(error).__name__


CONFIG_DIR = os.path.join(internal.PROJECT_ROOT, 'configs')
_search_path_added = []


def _add_search_path_once():
  if not _search_path_added:
    gin.add_config_file_search_path(CONFIG_DIR)
    _search_path_added.append(CONFIG_DIR)


def load_config(gin_configs=(), gin_bindings=()):
  """Parses gin files and bindings and returns the Config.

  `include 'NAME.gin'` inside a gin file finds files of the project's configs/ folder.

  Raises:
    ConfigError: a missing gin file, or an unknown configurable or parameter (never skipped).
  """
  for path in gin_configs:
    if not os.path.isfile(path):
      raise ConfigError(f'Gin config file not found: {path}. Pass an existing file to --gin_configs.')
  gin_setup.register_all()
  gin.clear_config()
  _add_search_path_once()
  try:
    gin_setup.prepare(gin_configs, [CONFIG_DIR])  # quiet include lookups; missing include: 1 line
    gin.parse_config_files_and_bindings(list(gin_configs), list(gin_bindings),
                                        skip_unknown=False)
  except (ValueError, KeyError, SyntaxError, ImportError, TypeError, OSError) as e:
    raise ConfigError(f'Bad gin configuration: {_first_line(e)}') from None  # OSError: include
  try:
    return Config()
  except (ValueError, TypeError) as e:
    raise ConfigError(f'Bad gin configuration: {_first_line(e)}') from None
