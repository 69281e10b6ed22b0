"""Checks a data folder against the tree the loaders read (docs/data.md) and says which of the
paper's tables can run on it.

`check(dataset, root, ...)` returns a `Report`: lines on what is present, lines on what is
missing or broken, and per table (dataset x views, plus DTU's object metrics) the scenes it can
run on. It looks at exactly what the loaders and the paper configs use:
  DTU      the tree `dtu_layout.find_layout` finds (RegNeRF's or the release's; its root,
           Rectified/ or Rectified/images/ may be passed): scanN/ light-3 images of the split's
           train and test ids, the 49 Calibration/cal18/pos_{i:03d}.txt (all of them set the
           re-centring), the object masks of the test ids (eval only), image sides divisible by 4;
  LLFF     root/{scene}/poses_bounds.npy ([N, 17]) and images_8/ with N images of about
           hwf / 8 pixels (the loader allows 1 pixel), enough non-test images for 9 views;
  Blender  root/{scene}/transforms_{train,test}.json, the images of the 8 few-shot train ids and
           of the 25 evenly spaced test views, sides divisible by 2.
A root that is itself one LLFF or Blender scene folder is checked as that single scene.
"""
import dataclasses
import json
import os
from typing import List, Optional, Tuple

import numpy as np
from PIL import Image


from internal.core import errors
from internal.data import dtu
from internal.data import dtu_layout
from internal.data import llff
from internal.data import views as views_lib

DATASETS = ('dtu', 'llff', 'blender')
PAPER_SCENES = {
    'dtu': tuple(f'scan{n}' for n in (8, 21, 30, 31, 34, 38, 40, 41, 45, 55, 63, 82, 103, 110,
                                      114)),
    'llff': ('fern', 'flower', 'fortress', 'horns', 'leaves', 'orchids', 'room', 'trex'),
    'blender': ('chair', 'drums', 'ficus', 'hotdog', 'lego', 'materials', 'mic', 'ship'),
}
PAPER_VIEWS = {'dtu': (3, 6, 9), 'llff': (3, 6, 9), 'blender': (8,)}
# Config.factor of configs/{dtu,llff,blender}.gin (tests/check_data_test.py compares).
PAPER_FACTORS = {'dtu': 4, 'llff': 8, 'blender': 2}
DTU_RELEASE_SIZE = (1200, 1600)  # (h, w) of DTU's Rectified images (MVSNet's 640x512 are others)
DATASET_NAMES = {'dtu': 'DTU', 'llff': 'LLFF', 'blender': 'Blender'}
MAX_LISTED = 4  # names listed per line before "..."


@dataclasses.dataclass
class SceneResult:
  """One scene: `views` it can be trained and evaluated with, whether it has object masks
  (DTU; None elsewhere), and one-line `present` / `missing` notes."""
  name: str
  absent: bool = False  # the scene folder does not exist
  views: Tuple[int, ...] = ()
  masks: Optional[bool] = None
  present: List[str] = dataclasses.field(default_factory=list)
  missing: List[str] = dataclasses.field(default_factory=list)


@dataclasses.dataclass
class Report:
  """What `check` found: a title, present / missing lines, table lines (text, complete?) and
  the layout found (DTU; '' elsewhere)."""
  title: str
  present: List[str]
  missing: List[str]
  tables: List[Tuple[str, bool]]
  layout: str = ''

  @property
  def complete(self):
    """True when every table can run on every scene checked."""
    return all(ok for _, ok in self.tables) and not self.missing


def listed(names, limit=MAX_LISTED):
  """'a, b, c' or 'a, b, c, d ... (+n)' for long lists."""
  names = list(names)
  text = ', '.join(map(str, names[:limit]))
  return text + (f' ... (+{len(names) - limit})' if len(names) > limit else '')


def image_size(path):
  """(height, width) of an image file from its header, or None when it cannot be read."""
  try:
    with Image.open(path) as image:
      return image.size[1], image.size[0]
  except (OSError, ValueError):
    return None


def _sizes(paths):
  """{path: (h, w) or None} of existing `paths`."""
  return {p: image_size(p) for p in paths if os.path.isfile(p)}


def _rel(path, root):
  return os.path.relpath(path, root)


# DTU.


def _dtu_calibration(rect):
  """(number of readable pos_*.txt of the 49, [problem lines])."""
  ok, problems = 0, []
  for view_id in range(dtu.NUM_VIEWS):
    try:
      dtu.read_projection(dtu.calibration_path(rect, view_id))
      ok += 1
    except errors.DatasetError as e:
      problems.append(str(e).split(';')[0])
  return ok, problems


def _dtu_scan(root, rect, scan, mask_dir, factor, calibration_ok):
  """SceneResult of one scan."""
  splits = views_lib.load_splits()['dtu']
  train_ids, test_ids = splits['train_ids'], splits['test_ids']
  result = SceneResult(scan)
  scan_dir = os.path.join(rect, scan)
  if not os.path.isdir(scan_dir):
    result.absent = True
    return result
  used = sorted(set(train_ids) | set(test_ids))
  paths = {v: os.path.join(scan_dir, dtu.image_file(v)) for v in range(dtu.NUM_VIEWS)}
  absent = [v for v in used if not os.path.isfile(paths[v])]
  sizes = _sizes(paths[v] for v in used)
  unreadable = sorted(os.path.basename(p) for p, s in sizes.items() if s is None)
  shapes = sorted({s for s in sizes.values() if s is not None})
  bad_size = len(shapes) > 1 or any(h % factor or w % factor for h, w in shapes)
  present = sum(os.path.isfile(p) for p in paths.values())
  text = f'{scan}: {present} of {dtu.NUM_VIEWS} light-3 images'
  if shapes:
    h, w = shapes[0]
    text += f', {w}x{h} ({w // factor}x{h // factor} at factor {factor})'
    if (h, w) != DTU_RELEASE_SIZE:
      text += '; the DTU release\'s are 1600x1200'
  result.present.append(text)
  if absent:
    result.missing.append(f'{_rel(scan_dir, root)}/: {len(absent)} of the {len(used)} used images '
                          f'missing ({listed(dtu.image_file(v) for v in absent)})')
  if unreadable:
    result.missing.append(f'{_rel(scan_dir, root)}/: unreadable images ({listed(unreadable)})')
  if bad_size:
    result.missing.append(f'{_rel(scan_dir, root)}/: image sizes {listed(f"{w}x{h}" for h, w in shapes)}'
                          f'; all must be one size with sides divisible by the factor {factor}')
  if calibration_ok and not unreadable and not bad_size:
    result.views = tuple(v for v in PAPER_VIEWS['dtu']
                         if all(os.path.isfile(paths[i]) for i in train_ids[:v] + test_ids))
  if mask_dir is not None and os.path.isdir(mask_dir):
    number = dtu.scan_number(scan)
    masks = {v: dtu.mask_path(mask_dir, number, v) for v in test_ids}
    lacking = [v for v, p in masks.items() if not os.path.isfile(p)]
    mask_shapes = {s for s in _sizes(masks.values()).values()}
    wrong = shapes and any(s != shapes[0] for s in mask_shapes)
    if lacking:
      folder = os.path.dirname(masks[test_ids[0]])
      result.missing.append(f'{_rel(folder, root)}/: masks of {len(lacking)} of the '
                            f'{len(test_ids)} test views missing '
                            f'({listed(f"{v:03d}.png" for v in lacking)})')
    elif wrong:
      result.missing.append(f'{_rel(os.path.dirname(masks[test_ids[0]]), root)}/: mask size differs '
                            'from the images')
    result.masks = not lacking and not wrong
  return result


def check_dtu(root, scenes=None, mask_dir=None, factor=PAPER_FACTORS['dtu']):
  """Report of the DTU tree at `root` (`dtu_layout.find_layout`; masks from `mask_dir` or the
  layout's).

  Raises DatasetError when `root` holds neither layout's scans folder."""
  layout = dtu_layout.find_layout(root)
  base, rect = layout.root, layout.data_dir
  mask_dir = os.path.abspath(mask_dir) if mask_dir else layout.mask_dir
  present, missing = [], []
  scans = [f'scan{dtu.scan_number(s)}' for s in (scenes or PAPER_SCENES['dtu'])]
  calibrated, problems = _dtu_calibration(rect)
  cameras = _rel(layout.calibration_dir, base)
  if calibrated:
    present.append(f'{cameras}/: {calibrated} of {dtu.NUM_VIEWS} projection matrices')
  if problems:
    if not os.path.isdir(layout.calibration_dir):
      missing.append(f'{cameras}/: folder missing (the 49 camera matrices)')
    else:
      missing += [_rel_message(p, base) for p in problems[:MAX_LISTED]]
      if len(problems) > MAX_LISTED:
        missing.append(f'... and {len(problems) - MAX_LISTED} more calibration files')
  if not os.path.isdir(mask_dir):
    missing.append(f'{_rel(mask_dir, base)}/: mask folder missing (the object metrics need '
                   'it; pass --mask_dir if it is elsewhere)')
  results = [_dtu_scan(base, rect, s, mask_dir, factor, not problems) for s in scans]
  found = [r.name for r in results if r.present]
  if found:
    present.append(f'{_rel(rect, base)}/: {len(found)} of {len(scans)} scans ({listed(found)})')
  present += [line for r in results for line in r.present[:1]][:MAX_LISTED]
  if len(found) > MAX_LISTED:
    present.append(f'... and {len(found) - MAX_LISTED} more scans')
  with_masks = [r.name for r in results if r.masks]
  if with_masks:
    present.append(f'{_rel(mask_dir, base)}/: test-view masks of {len(with_masks)} scans '
                   f'({listed(with_masks)})')
  missing += _absent_line(results, f'{_rel(rect, base)}/: scan folders') + [
      line for r in results for line in r.missing]
  tables = _tables('dtu', results)
  masked = [r.name for r in results if r.masks and r.views]
  tables.append((f'DTU object metrics (masked): {len(masked)} of {len(results)} scans'
                 + _missing_text(results, masked), len(masked) == len(results)))
  title = f'DTU in {root} (paper configs: light 3, factor {factor})'
  return Report(title, present, missing, tables, layout.describe())


def _rel_message(message, root):
  """A loader message with the root prefix of its path removed."""
  return message.replace(root.rstrip(os.sep) + os.sep, '')


def _absent_line(results, what):
  """['<what> missing: a, b, ...'] for the scenes whose folder is absent, else []."""
  absent = [r.name for r in results if r.absent]
  return [f'{what} missing: {listed(absent, 2 * MAX_LISTED)}'] if absent else []


def _missing_text(results, ready):
  rest = [r.name for r in results if r.name not in ready]
  return f' (not: {listed(rest)})' if rest else ''


def _tables(dataset, results):
  """[(line, complete)] per paper view count: the scenes that can run it."""
  lines = []
  for views in PAPER_VIEWS[dataset]:
    ready = [r.name for r in results if views in r.views]
    lines.append((f'{DATASET_NAMES[dataset]} {views} views: {len(ready)} of {len(results)} '
                  f'scenes{_missing_text(results, ready)}', len(ready) == len(results)))
  return lines


# LLFF and Blender: one folder per scene.


def _scene_folders(root, dataset, scenes, marker):
  """[(name, folder)] to check, and names of other scene folders under root."""
  if os.path.isfile(os.path.join(root, marker)):
    return [(os.path.basename(os.path.normpath(root)), root)], []
  names = list(scenes or PAPER_SCENES[dataset])
  others = sorted(n for n in (os.listdir(root) if os.path.isdir(root) else [])
                  if n not in names and os.path.isfile(os.path.join(root, n, marker)))
  return [(n, os.path.join(root, n)) for n in names], others


def _llff_scene(root, name, folder, factor):
  result = SceneResult(name)
  if not os.path.isdir(folder):
    result.absent = True
    return result
  try:
    _, hwf, bounds = llff.read_poses_bounds(os.path.join(folder, 'poses_bounds.npy'))
  except errors.DatasetError as e:
    result.missing.append(_rel_message(str(e).split(';')[0], root))
    return result
  count = len(hwf)
  images = llff.image_folder(folder, factor)
  if not os.path.isdir(images):
    result.missing.append(f'{_rel(images, root)}/: folder missing (the images at factor '
                          f'{factor}; downsample images/ into it)')
    return result
  files = sorted(f for f in os.listdir(images) if f.lower().endswith(llff.IMAGE_EXTENSIONS))
  expected = np.asarray(hwf[0, :2], dtype=np.float64) / factor
  sizes = _sizes(os.path.join(images, f) for f in files)
  wrong = sorted(os.path.basename(p) for p, s in sizes.items()
                 if s is None or np.any(np.abs(np.asarray(s) - expected) > 1.0))
  shape = next((s for s in sizes.values() if s is not None), None)
  text = f'{name}: {count} poses, {len(files)} images in {os.path.basename(images)}/'
  if shape:
    text += f' of {shape[1]}x{shape[0]}'
  result.present.append(text)
  if len(files) != count:
    result.missing.append(f'{_rel(images, root)}/: {len(files)} images for {count} poses; they '
                          'must match one to one')
  if wrong:
    result.missing.append(f'{_rel(images, root)}/: {len(wrong)} image(s) not about '
                          f'{expected[1]:g}x{expected[0]:g} (hwf / {factor}) ({listed(wrong)})')
  if len(files) == count and not wrong:
    hold = views_lib.load_splits()['llff']['test_every']
    train = count - len(range(0, count, hold))
    result.views = tuple(v for v in PAPER_VIEWS['llff'] if v <= train)
    if len(result.views) < len(PAPER_VIEWS['llff']):
      result.missing.append(f'{name}: only {train} non-test images; the 9-view table needs 9')
  return result


def check_llff(root, scenes=None, factor=PAPER_FACTORS['llff']):
  """Report of an LLFF root (nerf_llff_data/) or of one scene folder."""
  folders, others = _scene_folders(root, 'llff', scenes, 'poses_bounds.npy')
  results = [_llff_scene(root, n, f, factor) for n, f in folders]
  return _folder_report('llff', root, f'factor {factor}: images_{factor}/', results, others)


def _read_frames(path):
  """The frames of a transforms file, or raises DatasetError."""
  try:
    with open(path) as f:
      frames = json.load(f)['frames']
  except (OSError, ValueError, KeyError, TypeError) as e:
    raise errors.DatasetError(f'{path}: not a transforms file ({errors.one_line(e)})') from e
  return frames


def _blender_scene(root, name, folder, factor):
  result = SceneResult(name)
  if not os.path.isdir(folder):
    result.absent = True
    return result
  splits = views_lib.load_splits()['blender']
  views = PAPER_VIEWS['blender'][0]
  needed = {'train': splits['train_ids'][:views]}
  counts = {}
  paths = []
  for split in ('train', 'test'):
    path = os.path.join(folder, f'transforms_{split}.json')
    if not os.path.isfile(path):
      result.missing.append(f'{_rel(path, root)}: missing')
      continue
    try:
      frames = _read_frames(path)
    except errors.DatasetError as e:
      result.missing.append(_rel_message(str(e), root))
      continue
    counts[split] = len(frames)
    ids = needed.get(split, list(views_lib.evenly_spaced(len(frames), splits['num_test_views'])))
    if max(ids) >= len(frames):
      result.missing.append(f'{_rel(path, root)}: {len(frames)} frames, but the few-shot ids go '
                            f'up to {max(ids)}')
      continue
    for i in ids:
      frame_path = frames[i].get('file_path', '') if isinstance(frames[i], dict) else ''
      image = os.path.join(folder, frame_path)
      paths.append(image if os.path.splitext(image)[1] else image + '.png')
  absent = [p for p in paths if not os.path.isfile(p)]
  sizes = _sizes(paths)
  bad = sorted(_rel(p, folder) for p, s in sizes.items()
               if s is None or s[0] % factor or s[1] % factor)
  shape = next((s for s in sizes.values() if s is not None), None)
  if counts:
    text = f'{name}: ' + ', '.join(f'{n} {s} frames' for s, n in counts.items())
    result.present.append(text + (f', {shape[1]}x{shape[0]}' if shape else ''))
  if absent:
    result.missing.append(f'{name}: {len(absent)} of the {len(paths)} used images missing '
                          f'({listed(_rel(p, folder) for p in absent)})')
  if bad:
    result.missing.append(f'{name}: images unreadable or with sides not divisible by {factor} '
                          f'({listed(bad)})')
  if len(counts) == 2 and not absent and not bad and not result.missing:
    result.views = (views,)
  return result


def check_blender(root, scenes=None, factor=PAPER_FACTORS['blender']):
  """Report of a Blender root (nerf_synthetic/) or of one scene folder."""
  folders, others = _scene_folders(root, 'blender', scenes, 'transforms_train.json')
  results = [_blender_scene(root, n, f, factor) for n, f in folders]
  return _folder_report('blender', root, f'factor {factor}', results, others)


def _folder_report(dataset, root, setting, results, others):
  present = [line for r in results for line in r.present]
  if len(present) > 2 * MAX_LISTED:
    present = present[:2 * MAX_LISTED] + [f'... and {len(present) - 2 * MAX_LISTED} more scenes']
  if others:
    present.append(f'other scene folders (pass --scenes to check them): {listed(others)}')
  missing = _absent_line(results, 'scene folders') + [
      line for r in results for line in r.missing]
  title = f'{DATASET_NAMES[dataset]} in {root} (paper configs: {setting})'
  return Report(title, present, missing, _tables(dataset, results))


def check(dataset, root, scenes=None, mask_dir=None, factor=None):
  """The `Report` of `root` for `dataset` (one of DATASETS); `factor` None: the paper's."""
  if dataset not in DATASETS:
    raise ValueError(f'dataset {dataset!r}; use one of {DATASETS}')
  factor = factor or PAPER_FACTORS[dataset]
  if dataset == 'dtu':
    return check_dtu(root, scenes, mask_dir, factor)
  if dataset == 'llff':
    return check_llff(root, scenes, factor)
  return check_blender(root, scenes, factor)


def format_report(report, max_missing=12):
  """The report as text: title, present, missing (at most `max_missing` lines), tables."""
  lines = [report.title] + ([f'layout: {report.layout}'] if report.layout else [])
  lines += ['present:'] + [f'  {line}' for line in report.present or ['nothing']]
  if report.missing:
    lines += ['missing or broken:'] + [f'  {line}' for line in report.missing[:max_missing]]
    if len(report.missing) > max_missing:
      lines.append(f'  ... and {len(report.missing) - max_missing} more')
  lines.append('tables:')
  lines += [f'  [{"ok" if ok else "--"}] {text}' for text, ok in report.tables]
  return '\n'.join(lines)
