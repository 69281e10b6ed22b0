"""Evaluates the latest checkpoint on the test views: images, metrics.json and metrics.csv.

    python eval.py --gin_configs configs/demo.gin
"""
import csv
import json
import os
import time

import imageio.v3 as iio
import numpy as np
import tqdm

from internal import datasets
from internal import experiment
from internal import image_metrics
from internal import render_utils


def to_uint8(image):
  return (np.clip(np.nan_to_num(image), 0, 1) * 255 + 0.5).astype(np.uint8)


def score(out, views, i):
  """Per-image metrics of a rendered test view."""
  metrics = {'name': views.names[i], 'psnr': image_metrics.psnr(out['rgb'], views.images[i]),
             'ssim': image_metrics.ssim(out['rgb'], views.images[i], window='uniform'),
             'lpips': None}  # LPIPS arrives with the evaluation module (DTU/LLFF issue).
  if views.depths is not None:
    valid = views.depths[i] > 0
    metrics.update(image_metrics.depth_errors(out['distance'], views.depths[i], valid))
  return metrics


def save_images(out, views, i, folder):
  depth = (out['distance'] - views.near) / (views.far - views.near)
  stem = os.path.join(folder, f'{i:03d}')
  iio.imwrite(stem + '_rgb.png', to_uint8(out['rgb']))
  iio.imwrite(stem + '_depth.png', to_uint8(depth))
  iio.imwrite(stem + '_acc.png', to_uint8(out['acc']))


def write_results(per_image, summary, folder):
  with open(os.path.join(folder, 'metrics.json'), 'w') as f:
    json.dump({'mean': summary, 'per_image': per_image}, f, indent=2)
  keys = [k for k in per_image[0] if k != 'name']
  with open(os.path.join(folder, 'metrics.csv'), 'w', newline='') as f:
    writer = csv.writer(f)
    writer.writerow(['name'] + keys)
    for m in per_image:
      writer.writerow([m['name']] + [m[k] for k in keys])
    writer.writerow(['mean'] + [summary.get(k) for k in keys])


def mean_metrics(per_image):
  keys = [k for k in per_image[0] if k != 'name' and per_image[0][k] is not None]
  return {k: float(np.mean([m[k] for m in per_image])) for k in keys}


def evaluate(config):
  """Renders and scores every test view; returns the mean metrics."""
  views = experiment.load_views(config, 'test')
  model = experiment.build_model()
  state = experiment.restore_state(config, model, views)
  step = int(state.step)
  render_fn = render_utils.make_render_fn(model, config)
  folder = os.path.join(config.checkpoint_dir, f'eval_step_{step}')
  os.makedirs(folder, exist_ok=True)
  per_image = []
  with tqdm.tqdm(total=views.num_images * views.h * views.w, desc='eval', unit='ray',
                 unit_scale=True, dynamic_ncols=True) as bar:
    for i in range(views.num_images):
      start = time.time()
      out = render_utils.render_image(render_fn, state.params, step,
                                      datasets.image_rays(views, i), config.render_chunk_size,
                                      progress=bar.update)
      metrics = score(out, views, i)
      metrics['render_seconds'] = time.time() - start
      per_image.append(metrics)
      save_images(out, views, i, folder)
  summary = mean_metrics(per_image)
  summary.update(step=step, num_images=views.num_images)
  for name in (folder, config.checkpoint_dir):  # The latest results also sit beside checkpoints.
    write_results(per_image, summary, name)
  print(json.dumps(summary, indent=2))
  return summary


def main():
  _, config = experiment.parse_flags(__doc__.splitlines()[0])
  evaluate(config)


if __name__ == '__main__':
  main()
