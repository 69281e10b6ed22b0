"""The one adapter from a Config to the numbers the train step and the renderers use.

`TrainSettings.from_config(config)` reads every training setting once: the optimizer, the
learning-rate schedule, clipping, the loss weights and their anneals, the frequency masks, the
near/far anneal, RegNeRF's patches and gradient accumulation. Below the run layer nothing reads a
Config; the step's pieces (train_utils) and the schedules of core take this object or its parts.
Every value keeps its python type (float, int, str, bool or None), so the jitted step closes over
the same static numbers as when it read the Config and traces the same.
"""
import dataclasses
from typing import Optional

from internal.core import freq_reg
from internal.core import schedules


@dataclasses.dataclass(frozen=True)
class LossWeights:
  """The weights and options of the colour, occlusion and distortion losses (Config's names in
  brackets).

  Attributes:
    color_reduction: losses.COLOR_REDUCTIONS (color_loss_reduction).
    coarse_mult: weight of every level but the last, colour and depth smoothness alike
      (coarse_loss_mult).
    occ_mult, occ_range, occ_wb_prior, occ_wb_range: FreeNeRF's occlusion loss (occ_reg_mult,
      occ_reg_range, occ_wb_prior, occ_wb_range).
    distortion_mult: mip-NeRF 360's distortion loss, 0 for none (distortion_mult).
  """
  color_reduction: str
  coarse_mult: float
  occ_mult: float
  occ_range: int
  occ_wb_prior: bool
  occ_wb_range: int
  distortion_mult: float


@dataclasses.dataclass(frozen=True)
class DepthTv:
  """RegNeRF's random patches and their depth smoothness loss.

  Attributes:
    mult: the weight at step 0; the patches are rendered only when it is > 0 (depth_tv_mult).
    mult_final, anneal_steps: the weight moves linearly to mult_final over anneal_steps; None for
      a constant weight (depth_tv_mult_final, depth_tv_anneal_steps).
    acc_weight: None, or the factor of the stop-gradient opacity weighting (depth_tv_acc_weight).
    kind: losses.TV_KINDS (depth_tv_type).
    patch_size, patch_batch_size: patches of patch_size^2 pixels per step.
  """
  mult: float
  mult_final: Optional[float]
  anneal_steps: int
  acc_weight: Optional[float]
  kind: str
  patch_size: int
  patch_batch_size: int

  def weight(self, step):
    """The annealed weight at `step`; scalar float32."""
    return schedules.linear_anneal(step, self.mult, self.mult_final, self.anneal_steps)


@dataclasses.dataclass(frozen=True)
class TrainSettings:
  """Every number of the train step.

  Attributes:
    seed: the PRNG seed (parameters: key(seed); the step's sampling: key(seed + 1)).
    white_background: composite onto white.
    adam_beta1, adam_beta2, adam_eps: Adam's moments.
    lr: the learning-rate schedule.
    grad_max_val, grad_max_norm: the release's clipping (0 disables either).
    skip_nonfinite_updates: keep the old state when an update is not finite.
    grad_accum_steps: micro-batches per update.
    masks: the frequency-mask schedule.
    losses: the colour, occlusion and distortion loss weights.
    near_far_steps, near_far_start, near_far_mid: RegNeRF's near/far anneal (steps, kept fraction
      at step 0, the point the range shrinks towards; anneal_near_far_steps,
      anneal_near_far_fraction, anneal_near_far_mid).
    depth_tv: RegNeRF's patches and depth smoothness.
  """
  seed: int
  white_background: bool
  adam_beta1: float
  adam_beta2: float
  adam_eps: float
  lr: schedules.LrSchedule
  grad_max_val: float
  grad_max_norm: float
  skip_nonfinite_updates: bool
  grad_accum_steps: int
  masks: freq_reg.MaskSchedule
  losses: LossWeights
  near_far_steps: int
  near_far_start: float
  near_far_mid: float
  depth_tv: DepthTv

  @classmethod
  def from_config(cls, config):
    """The settings of a Config."""
    return cls(
        seed=config.seed, white_background=config.white_background,
        adam_beta1=config.adam_beta1, adam_beta2=config.adam_beta2, adam_eps=config.adam_eps,
        lr=schedules.LrSchedule(
            kind=config.lr_schedule, lr_init=config.lr_init, lr_final=config.lr_final,
            max_steps=config.max_steps, lr_delay_steps=config.lr_delay_steps,
            lr_delay_mult=config.lr_delay_mult, lr_decay_rate=config.lr_decay_rate,
            lr_decay_steps=config.lr_decay_steps),
        grad_max_val=config.grad_max_val, grad_max_norm=config.grad_max_norm,
        skip_nonfinite_updates=config.skip_nonfinite_updates,
        grad_accum_steps=config.grad_accum_steps,
        masks=mask_schedule(config),
        losses=LossWeights(
            color_reduction=config.color_loss_reduction, coarse_mult=config.coarse_loss_mult,
            occ_mult=config.occ_reg_mult, occ_range=config.occ_reg_range,
            occ_wb_prior=config.occ_wb_prior, occ_wb_range=config.occ_wb_range,
            distortion_mult=config.distortion_mult),
        near_far_steps=config.anneal_near_far_steps,
        near_far_start=config.anneal_near_far_fraction,
        near_far_mid=config.anneal_near_far_mid,
        depth_tv=DepthTv(
            mult=config.depth_tv_mult, mult_final=config.depth_tv_mult_final,
            anneal_steps=config.depth_tv_anneal_steps, acc_weight=config.depth_tv_acc_weight,
            kind=config.depth_tv_type, patch_size=config.patch_size,
            patch_batch_size=config.patch_batch_size))


def mask_schedule(config):
  """The frequency-mask schedule of a Config (the renderers need only this part).

  T comes from freq_reg_end_steps or freq_reg_end_ratio of max_steps, read only when freq_reg is
  on (a config without frequency regularization need not set either).
  """
  if not config.freq_reg:
    return freq_reg.MaskSchedule(enabled=False, mode=config.freq_reg_mode,
                                 fixed_ratio=config.freq_reg_fixed_ratio)
  end = freq_reg.regularization_end(config.max_steps, config.freq_reg_end_steps,
                                    config.freq_reg_end_ratio)
  return freq_reg.MaskSchedule(enabled=True, mode=config.freq_reg_mode, end_step=end,
                               fixed_ratio=config.freq_reg_fixed_ratio)
