"""The paper's tables (Markdown and CSV) from per-scene eval results (scripts/make_tables.py,
scripts/reproduce.py).

A run is a folder holding metrics.json (written by eval.py, with its run_info block) and the run's
config.gin; eval.py's eval_step_N copies have no config.gin and are skipped. Runs are grouped by
dataset, method, number of train views and metric options; a cell averages the per-scene means
over the scenes found, and its "Scenes" column says how many of the expected scenes (DTU's 15
scans, LLFF's 8 scenes) that is. Missing scenes are listed under the table and in the notes
`make_tables` returns. It writes DIR/tables.md and DIR/tables.csv.
"""
import collections
import csv
import itertools
import json
import os

from internal.config import configs
from internal.core import errors

PAPER_FILE = os.path.join(configs.CONFIG_DIR, 'paper_numbers.json')
DATASET_NAMES = {'dtu': 'DTU', 'llff': 'LLFF', 'blender': 'Blender'}
OBJECT_COLUMNS = (('object_psnr', 'Obj. PSNR', '.2f'), ('object_ssim', 'Obj. SSIM', '.3f'),
                  ('object_lpips', 'Obj. LPIPS', '.3f'), ('object_average', 'Obj. Avg.', '.3f'))
FULL_COLUMNS = (('psnr', 'PSNR', '.2f'), ('ssim', 'SSIM', '.3f'), ('lpips', 'LPIPS', '.3f'),
                ('average', 'Avg.', '.3f'))
DEPTH_COLUMNS = (('depth_mae', 'Depth MAE', '.4f'), ('depth_rmse', 'Depth RMSE', '.4f'),
                 ('pseudo_depth_mae', 'Pseudo-GT depth MAE', '.4f'),
                 ('paper_depth_error', "Depth error (paper's metric)", '.2f'))
ALWAYS_SHOWN = ('depth_mae', 'depth_rmse')
OPTION_KEYS = ('lpips_input_range', 'ssim_window', 'dtu_resize_mode')
# One table cell: the runs of one dataset, method, view count and metric options. `expected` is
# the paper's scene list for the dataset, else every scene seen in any run of that dataset.
Cell = collections.namedtuple('Cell', 'dataset method views options scenes expected values')


def canonical_scene(dataset, scene):
  """DTU scans as 'scanN' (a bare 'N' gets the prefix); other names unchanged."""
  return f'scan{scene}' if dataset == 'dtu' and str(scene).isdigit() else str(scene)


def _read_run(folder, notes):
  """One run's record from folder/metrics.json, or None (with a line in `notes`) when it has no
  run_info."""
  path = os.path.join(folder, 'metrics.json')
  with open(path) as f:
    metrics = json.load(f)
  info = metrics.get('run_info')
  if not info:
    notes.append(f'skipped {path}: no run_info block (evaluate it again with the current '
                 'eval.py)')
    return None
  options = metrics.get('options') or {}
  dataset = info['dataset_loader']
  return {'dataset': dataset, 'method': info['method'], 'views': info['num_train_views'],
          'scene': canonical_scene(dataset, info['scene']), 'step': info.get('step'),
          'options': tuple(options.get(k) for k in OPTION_KEYS), 'mean': metrics['mean'],
          'path': path}


def find_runs(root, notes=None):
  """Records of every run folder under root; of runs with the same key, the latest step wins.

  Skipped folders and duplicate runs are told in `notes` (a list of lines) when given.
  """
  notes = [] if notes is None else notes
  if not os.path.isdir(root):
    raise errors.FreenerfError(f'{root} is not a folder; pass the folder that holds the run '
                               'folders.')
  latest = {}
  for folder, _, files in sorted(os.walk(root)):
    if 'metrics.json' not in files or 'config.gin' not in files:
      continue
    record = _read_run(folder, notes)
    if record is None:
      continue
    key = (record['dataset'], record['method'], record['views'], record['options'],
           record['scene'])
    if key in latest:
      older, newer = sorted([latest[key], record], key=lambda r: r['step'] or 0)
      notes.append(f'duplicate run {key[:3] + key[4:]}: using {newer["path"]}, not '
                   f'{older["path"]}')
      record = newer
    latest[key] = record
  return list(latest.values())


def _mean_over_scenes(records, key):
  """Mean of one metric over the cell's scenes; None unless every scene has it (NaN stays NaN)."""
  values = [r['mean'].get(key) for r in records]
  if not values or any(v is None for v in values):
    return None
  return sum(values) / len(values)


def _expected_scenes(dataset, records, paper):
  listed = paper.get('expected_scenes', {}).get(dataset)
  if listed:
    return list(listed)
  return sorted({r['scene'] for r in records if r['dataset'] == dataset})


def build_cells(records, paper):
  """Cells of every (dataset, method, views, options) found. For a dataset with runs and a paper
  view-count list, also (empty) cells for every method x view count not run."""
  groups = collections.defaultdict(list)
  for r in records:
    groups[(r['dataset'], r['method'], r['views'], r['options'])].append(r)
  for dataset, views_list in paper.get('view_counts', {}).items():
    found = [key for key in groups if key[0] == dataset]
    methods = {key[1] for key in found} | set(paper.get('quality', {}).get(dataset, {})) | set(
        paper.get('depth', {}).get(dataset, {}))
    for options in {key[3] for key in found}:  # Nothing for datasets without runs.
      for method in methods:
        for views in views_list:
          groups.setdefault((dataset, method, views, options), [])
  keys = [k for k, _, _ in OBJECT_COLUMNS + FULL_COLUMNS + DEPTH_COLUMNS[:2]]
  return [Cell(d, m, v, o, sorted(r['scene'] for r in rs), _expected_scenes(d, records, paper),
               {k: _mean_over_scenes(rs, k) for k in keys})
          for (d, m, v, o), rs in groups.items()]


def _sort_key(cell):
  return (cell.dataset, cell.method, cell.views is None, cell.views or 0, str(cell.options))


def _missing(cell):
  return [s for s in cell.expected if s not in cell.scenes]


def _views_text(views):
  return 'all' if views is None else str(views)


def _fmt(value, spec):
  return '–' if value is None else format(value, spec)


def _paper_values(paper, dataset, method, views):
  """{metric: published value} of one (dataset, method, views); empty when none."""
  values = dict(paper.get('quality', {}).get(dataset, {}).get(method, {}).get(str(views), {}))
  depth = paper.get('depth', {}).get(dataset, {}).get(method, {}).get(str(views))
  if depth is not None:
    values['paper_depth_error'] = depth
  return values


def _options_text(options):
  named = [f'{k} = {v}' for k, v in zip(OPTION_KEYS, options) if v is not None]
  return ', '.join(named) if named else 'not recorded'


def _markdown_table(columns, rows):
  lines = ['| ' + ' | '.join(columns) + ' |', '|' + '---|' * len(columns)]
  return lines + ['| ' + ' | '.join(row) + ' |' for row in rows]


def _rows(cells, paper, columns, mixed):
  """Table rows: per (method, views) our cells (one per options), then the paper's row."""
  rows = []
  for (dataset, method, views), group in itertools.groupby(
      cells, key=lambda c: (c.dataset, c.method, c.views)):
    head = [method, _views_text(views)]
    for cell in group:
      source = f'ours ({_options_text(cell.options)})' if mixed else 'ours'
      rows.append(head + [source, f'{len(cell.scenes)}/{len(cell.expected)}'] +
                  [_fmt(cell.values.get(k), s) for k, _, s in columns])
    published = _paper_values(paper, dataset, method, views)
    if any(k in published for k, _, _ in columns):
      rows.append(head + ['paper', '–'] + [_fmt(published.get(k), s) for k, _, s in columns])
  return rows


def _published_keys(paper, dataset):
  quality = paper.get('quality', {}).get(dataset, {})
  keys = {k for by_views in quality.values() for values in by_views.values() for k in values}
  return keys | ({'paper_depth_error'} if paper.get('depth', {}).get(dataset) else set())


def dataset_section(dataset, cells, paper):
  """Markdown lines of one dataset: the image-quality table, the depth table, missing scenes."""
  cells = sorted(cells, key=_sort_key)
  mixed = len({c.options for c in cells}) > 1
  shown = _published_keys(paper, dataset) | {k for c in cells for k, v in c.values.items()
                                             if v is not None}
  quality_cols = tuple(c for c in OBJECT_COLUMNS if c[0] in shown) + FULL_COLUMNS
  depth_cols = tuple(c for c in DEPTH_COLUMNS if c[0] in shown or c[0] in ALWAYS_SHOWN)
  names = ['Method', 'Views', 'Source', 'Scenes']
  lines = [f'## {DATASET_NAMES.get(dataset, dataset)}', '']
  if not mixed:
    lines += [f'Ours: {_options_text(cells[0].options)}.', '']
  lines += ['### Image quality', ''] + _markdown_table(
      names + [n for _, n, _ in quality_cols], _rows(cells, paper, quality_cols, mixed))
  lines += ['', '### Depth error', ''] + _markdown_table(
      names + [n for _, n, _ in depth_cols], _rows(cells, paper, depth_cols, mixed))
  missing = [f'- {c.method}, {_views_text(c.views)} views: {", ".join(_missing(c))}'
             for c in cells if _missing(c)]
  if missing:
    source = ('listed in the paper numbers' if paper.get('expected_scenes', {}).get(dataset)
              else 'seen in any run of this dataset')
    lines += ['', f'Missing scenes (of the {len(cells[0].expected)} {source}):'] + missing
  return lines + ['']


def markdown(cells, paper):
  """The whole Markdown document."""
  lines = ['# Results', '',
           'LPIPS: VGG16 with the v0.1 linear layers. The LPIPS input range of our runs is stated '
           'per dataset (standard: images scaled to [-1, 1]; released: fed in [0, 1]); the paper '
           f'rows used {paper.get("lpips_input_range", "an unknown range")}. Paper rows hold '
           'published numbers only (– where none).',
           'A cell averages per-scene means over the scenes found ("Scenes": found/expected); '
           'Avg. is thus the mean of per-image Average errors. '
           "Depth MAE/RMSE are against the scenes' true depth; pseudo-GT depth (Config."
           "pseudo_depth_dir) and the paper's depth error are against a mip-NeRF trained on all "
           'views.', '']
  for dataset in sorted({c.dataset for c in cells}):
    lines += dataset_section(dataset, [c for c in cells if c.dataset == dataset], paper)
  return '\n'.join(lines)


CSV_FIELDS = (['dataset', 'method', 'views', 'source'] + list(OPTION_KEYS) +
              ['scenes_found', 'scenes_expected', 'missing_scenes'] +
              [k for k, _, _ in OBJECT_COLUMNS + FULL_COLUMNS + DEPTH_COLUMNS])


def csv_rows(cells, paper):
  """One row per cell (source 'ours') and per published (dataset, method, views) ('paper')."""
  rows, done = [], set()
  for cell in sorted(cells, key=_sort_key):
    rows.append(dict(cell.values, dataset=cell.dataset, method=cell.method, views=cell.views,
                     source='ours', scenes_found=len(cell.scenes),
                     scenes_expected=len(cell.expected), missing_scenes=' '.join(_missing(cell)),
                     **dict(zip(OPTION_KEYS, cell.options))))
    key = (cell.dataset, cell.method, cell.views)
    published = _paper_values(paper, *key)
    if published and key not in done:
      done.add(key)
      rows.append(dict(published, dataset=cell.dataset, method=cell.method, views=cell.views,
                       source='paper', lpips_input_range=paper.get('lpips_input_range')))
  return rows


def write_tables(cells, paper, out_dir):
  """Writes out_dir/tables.md and out_dir/tables.csv; returns their paths."""
  os.makedirs(out_dir, exist_ok=True)
  md_path, csv_path = os.path.join(out_dir, 'tables.md'), os.path.join(out_dir, 'tables.csv')
  with open(md_path, 'w') as f:
    f.write(markdown(cells, paper))
  with open(csv_path, 'w', newline='') as f:
    writer = csv.DictWriter(f, fieldnames=CSV_FIELDS)
    writer.writeheader()
    writer.writerows(csv_rows(cells, paper))
  return md_path, csv_path


def load_paper_numbers(path=PAPER_FILE):
  """The published numbers (configs/paper_numbers.json); ConfigError when unreadable."""
  try:
    with open(path) as f:
      return json.load(f)
  except (OSError, ValueError) as e:
    raise errors.ConfigError(f'cannot read the paper numbers {path} ({errors.one_line(e)}); '
                             'restore it or name another file (scripts.make_tables --paper '
                             'FILE)') from e


def missing_lines(cells):
  """One line per cell that lacks some of its dataset's expected scenes."""
  return [f'{cell.dataset} {cell.method} {_views_text(cell.views)} views: {len(cell.scenes)}/'
          f'{len(cell.expected)} scenes; missing {" ".join(_missing(cell))}'
          for cell in sorted(cells, key=_sort_key) if _missing(cell)]


def make_tables(runs_dir, out_dir, paper_path=PAPER_FILE):
  """Reads every run under runs_dir and writes out_dir/tables.{md,csv}.

  Returns:
    (the written paths, notes: skipped folders, duplicate runs and cells that lack scenes).
  """
  paper = load_paper_numbers(paper_path)
  notes = []
  records = find_runs(runs_dir, notes)
  if not records:
    raise errors.FreenerfError(f'no run folders (metrics.json with run_info beside config.gin) '
                               f'under {runs_dir}.')
  cells = build_cells(records, paper)
  return write_tables(cells, paper, out_dir), notes + missing_lines(cells)
