"""What train.py tells the user before and early in a run: a short banner and the projected time."""
from internal.run import evaluation


def _duration(seconds):
  """'3h 05m', '12m 40s' or '9s'."""
  seconds = int(round(seconds))
  hours, rest = divmod(seconds, 3600)
  minutes, secs = divmod(rest, 60)
  if hours:
    return f'{hours}h {minutes:02d}m'
  return f'{minutes}m {secs:02d}s' if minutes else f'{secs}s'


def run_banner(config, train_views, num_devices, start_step):
  """The lines printed before training: data, views, method, schedule, devices, output."""
  info = evaluation.run_info(config, start_step)
  ids = ', '.join(str(int(i)) for i in train_views.ids)
  resume = f', resuming at step {start_step}' if start_step else ''
  return [
      f"dataset {config.dataset_loader}, scene {info['scene']} ({config.data_dir})",
      f'train views: {len(train_views.ids)} (ids {ids}), {train_views.w} x {train_views.h} pixels',
      f"method {info['method']}: {config.max_steps} steps{resume}, batch {config.batch_size} "
      f'rays on {num_devices} device(s)',
      f'output: {config.checkpoint_dir}',
  ]


def projection(seconds_per_step, step, max_steps):
  """One line: the measured speed and the training time the remaining steps will take."""
  left = max(max_steps - step, 0)
  return (f'{seconds_per_step:.3f} s per step measured: about {_duration(left * seconds_per_step)} '
          f'of training for the {left} steps left (evaluations not included)')
