"""Your own photos -> an LLFF scene folder, with COLMAP run through pycolmap (an optional
dependency, `pip install -r requirements-colmap.txt`, imported only when COLMAP runs).

Layout of DIR after `process(DIR)`:
  DIR/images/             the photos (.png/.jpg/.jpeg, one camera and zoom), as taken; the ones
                          COLMAP could not register are moved to DIR/unregistered/
  DIR/colmap/             COLMAP's workspace: database.db, sparse/{k}/ (the mapper's models),
                          undistorted/ (images and model of the undistorted PINHOLE camera)
  DIR/poses_bounds.npy    from the undistorted model by `colmap_llff.convert`, one row per
                          registered photo in name order
  DIR/images_{f}/         the undistorted images, centre-cropped to a multiple of the largest
                          factor (the crop moves the principal point with it), block-mean
                          downsampled by f (`image_io.downsample`), as {stem}.png

Stages: photos checked (each decoded), features (SIFT, one shared camera), matching (exhaustive
up to EXHAUSTIVE_MAX photos, sequential in name order beyond), incremental mapping, undistortion,
downsampling, poses. Each reports one line with counts and seconds through `log`.
"""
import contextlib
import dataclasses
import os
import shutil
import time
from typing import Tuple

import imageio.v3 as iio
import numpy as np
import tqdm

from internal.core import errors
from internal.core.errors import DatasetError
from internal.data import colmap
from internal.data import colmap_llff
from internal.data import image_io
from internal.data import llff

EXHAUSTIVE_MAX = 100  # photos up to which every pair is matched; sequential matching beyond
MATCHERS = ('auto', 'exhaustive', 'sequential')
MIN_REGISTERED = 3  # LLFF's few-shot split needs train and test views
DEFAULT_FACTORS = (4, 8)
CAMERA_MODELS = ('SIMPLE_RADIAL', 'RADIAL', 'OPENCV', 'SIMPLE_PINHOLE', 'PINHOLE')
OUTPUTS = ('colmap', 'poses_bounds.npy')  # plus images_{f}/
INSTALL = 'pip install -r requirements-colmap.txt -c constraints.txt'


@dataclasses.dataclass(frozen=True)
class Result:
  """What `process` made: registered and moved-aside photo names, the poses file, the image
  folders written and the converter's warnings."""
  registered: Tuple[str, ...]
  unregistered: Tuple[str, ...]
  poses_path: str
  folders: Tuple[str, ...]
  warnings: Tuple[str, ...]


def choose_matcher(num_photos, matcher='auto'):
  """'exhaustive' or 'sequential': `matcher` itself, or for 'auto' by the number of photos."""
  if matcher not in MATCHERS:
    raise errors.ConfigError(f'matcher {matcher!r}; use one of {", ".join(MATCHERS)}')
  if matcher != 'auto':
    return matcher
  return 'exhaustive' if num_photos <= EXHAUSTIVE_MAX else 'sequential'


def list_photos(folder):
  """The sorted photo names of `folder` (DatasetError when it is missing, has fewer than
  MIN_REGISTERED photos, or two photos share a stem, which images_{f}/*.png would merge)."""
  if not os.path.isdir(folder):
    raise DatasetError(f'{folder}: no such folder; put your photos in it (the scene folder '
                       'given must hold images/)')
  names = sorted(f for f in os.listdir(folder) if f.lower().endswith(llff.IMAGE_EXTENSIONS))
  if len(names) < MIN_REGISTERED:
    raise DatasetError(f'{folder}: {len(names)} photo(s) ({", ".join(llff.IMAGE_EXTENSIONS)}); '
                       f'at least {MIN_REGISTERED} are needed, 20-60 work best')
  stems = [os.path.splitext(n)[0] for n in names]
  clash = sorted({s for s in stems if stems.count(s) > 1})
  if clash:
    raise DatasetError(f'{folder}: photos {", ".join(clash[:4])} exist with two extensions; '
                       'rename or remove one of each')
  return names


def check_photos(folder, names, progress=True):
  """(h, w) of the photos, each decoded once (`image_io.read_image`: DatasetError naming a corrupt
  file); DatasetError when their sizes differ (one camera and zoom is assumed)."""
  sizes = {}
  for name in tqdm.tqdm(names, desc='photos', unit='photo', disable=not progress, leave=False):
    sizes[name] = image_io.read_image(os.path.join(folder, name)).shape[:2]
  first = sizes[names[0]]
  other = next((n for n in names if sizes[n] != first), None)
  if other is not None:
    raise DatasetError(f'{folder}: {names[0]} is {first[1]}x{first[0]} but {other} is '
                       f'{sizes[other][1]}x{sizes[other][0]}; the photos must come from one '
                       'camera and zoom: remove the odd ones')
  return first


def clear_outputs(scene_dir, factors, overwrite):
  """Removes the outputs of an earlier run with `overwrite`; DatasetError naming them without."""
  paths = [os.path.join(scene_dir, p) for p in OUTPUTS + tuple(f'images_{f}' for f in factors)]
  present = [p for p in paths if os.path.exists(p)]
  if present and not overwrite:
    raise DatasetError(f'{scene_dir}: holds {", ".join(os.path.basename(p) for p in present)} '
                       'of an earlier run; pass --overwrite to redo them')
  for path in present:
    if os.path.isdir(path):
      shutil.rmtree(path)
    else:
      os.remove(path)


def main_model(models, folder):
  """The id of the model of `models` {id: frozenset of image names} that registers the most
  images; DatasetError when it has fewer than MIN_REGISTERED of `folder`'s photos, or when the
  photos split: another model registers MIN_REGISTERED or more photos that it lacks (a model of
  COLMAP's failed starts, inside the main one but for a photo or two, is no split: those photos
  count as unregistered)."""
  if not models:
    raise DatasetError(f'{folder}: COLMAP registered none of the photos; take them with more '
                       'overlap (each scene point in several photos) and more texture')
  best = max(models, key=lambda k: (len(models[k]), -k))
  separate = [k for k in models
              if k != best and len(models[k] - models[best]) >= MIN_REGISTERED]
  if separate:
    sizes = sorted((len(models[k]) for k in [best] + separate), reverse=True)
    raise DatasetError(f'{folder}: the photos split into {len(sizes)} separate reconstructions '
                       f'of {", ".join(map(str, sizes))} images; take photos that link the '
                       'groups (more overlap) or keep one group in images/')
  if len(models[best]) < MIN_REGISTERED:
    raise DatasetError(f'{folder}: COLMAP registered only {len(models[best])} photo(s) '
                       f'({", ".join(sorted(models[best]))}); at least {MIN_REGISTERED} are '
                       'needed: take more photos with more overlap and texture')
  return best


def move_unregistered(folder, names, registered, target):
  """Moves the photos of `names` not in `registered` from `folder` into `target`; returns them."""
  moved = tuple(n for n in names if n not in registered)
  if moved:
    os.makedirs(target, exist_ok=True)
  for name in moved:
    os.replace(os.path.join(folder, name), os.path.join(target, name))
  return moved


def cropped_camera(camera, multiple):
  """(top, left, PINHOLE camera) of the centred crop of `camera` (PINHOLE, or SIMPLE_PINHOLE,
  which COLMAP's undistortion keeps) to sides divisible by `multiple`: the principal point moves
  by the crop's offset."""
  if camera.model == 'SIMPLE_PINHOLE':
    f, cx, cy = camera.params
    camera = dataclasses.replace(camera, model='PINHOLE', params=np.array([f, f, cx, cy]))
  if camera.model != 'PINHOLE':
    raise DatasetError(f'camera {camera.id} is {camera.model}; undistortion gives PINHOLE')
  height, width = camera.height - camera.height % multiple, camera.width - camera.width % multiple
  if min(height, width) < multiple:
    raise DatasetError(f'camera {camera.id}: {camera.width}x{camera.height} pixels, too small to '
                       f'downsample by {multiple}')
  top, left = (camera.height % multiple) // 2, (camera.width % multiple) // 2
  fx, fy, cx, cy = camera.params
  params = np.array([fx, fy, cx - left, cy - top])
  return top, left, dataclasses.replace(camera, width=width, height=height, params=params)


def write_downsampled(source, names, scene_dir, crop, factors, progress=True):
  """Writes scene_dir/images_{f}/{stem}.png of the images `names` in `source`: cropped by
  `crop` = (top, left, height, width), then block means over f x f pixels. Returns the folders."""
  top, left, height, width = crop
  folders = [llff.image_folder(scene_dir, f) for f in factors]
  for folder in folders:
    os.makedirs(folder, exist_ok=True)
  for name in tqdm.tqdm(names, desc='images', unit='image', disable=not progress, leave=False):
    image = image_io.read_image(os.path.join(source, name))[..., :3]
    image = image[top:top + height, left:left + width][None]
    stem = os.path.splitext(name)[0]
    for factor, folder in zip(factors, folders):
      small = image_io.downsample(image, factor)[0]
      iio.imwrite(os.path.join(folder, stem + '.png'), image_io.to_uint8(small))
  return tuple(folders)


def cropped_model(model, multiple):
  """(model with its one camera cropped by `cropped_camera`, (top, left, height, width))."""
  if len(model.cameras) != 1:
    raise DatasetError(f'{model.paths[0]}: {len(model.cameras)} cameras; the photos were '
                       'extracted with one shared camera, so one is expected')
  (camera_id, camera), = model.cameras.items()
  top, left, camera = cropped_camera(camera, multiple)
  return (dataclasses.replace(model, cameras={camera_id: camera}),
          (top, left, camera.height, camera.width))


@contextlib.contextmanager
def _stage(log, name):
  """Times a stage; the body appends its summary text to the yielded list."""
  start, parts = time.perf_counter(), []
  yield parts
  log(f'{name}: {"; ".join(parts)} ({time.perf_counter() - start:.1f} s)')


def _import_pycolmap(scene_dir):
  try:
    import pycolmap  # pylint: disable=import-outside-toplevel  (optional dependency)
  except ImportError as e:
    raise errors.FreenerfError(f'{scene_dir}: running COLMAP on the photos needs pycolmap, which '
                               f'is not installed: {INSTALL}') from e
  return pycolmap


@contextlib.contextmanager
def _colmap_log(pycolmap, verbose):
  """COLMAP's own log on stderr when `verbose`, else only its errors."""
  old = pycolmap.logging.minloglevel, pycolmap.logging.logtostderr
  pycolmap.logging.minloglevel = 0 if verbose else 2
  pycolmap.logging.logtostderr = verbose
  try:
    yield
  finally:
    pycolmap.logging.minloglevel, pycolmap.logging.logtostderr = old


def _features(pycolmap, database, image_dir, names, camera_model, log):
  reader = pycolmap.ImageReaderOptions()
  reader.camera_model = camera_model
  with _stage(log, 'features') as parts:
    pycolmap.extract_features(database, image_dir, image_names=names,
                              camera_mode=pycolmap.CameraMode.SINGLE, reader_options=reader)
    with pycolmap.Database.open(database) as db:
      keypoints, cameras, count = db.num_keypoints(), db.num_cameras(), db.num_images()
    parts.append(f'{count} photos, {keypoints} SIFT keypoints ({keypoints // max(count, 1)} per '
                 f'photo), {cameras} shared {camera_model} camera')


def _matching(pycolmap, database, matcher, num_photos, log):
  with _stage(log, f'matching ({matcher})') as parts:
    if matcher == 'exhaustive':
      pycolmap.match_exhaustive(database)
    else:
      pycolmap.match_sequential(database)  # neighbours in name order (capture order)
    with pycolmap.Database.open(database) as db:
      verified = db.num_verified_image_pairs()
    parts.append(f'{verified} of {num_photos * (num_photos - 1) // 2} photo pairs verified')


def _mapping(pycolmap, database, image_dir, sparse_dir, num_photos, log, progress):
  """{model id: frozenset of registered names} of COLMAP's incremental mapper."""
  options = pycolmap.IncrementalPipelineOptions()
  options.min_model_size = MIN_REGISTERED  # COLMAP's 10 would hide small groups of a split
  os.makedirs(sparse_dir, exist_ok=True)
  pycolmap.set_random_seed(0)
  with _stage(log, 'mapping') as parts, tqdm.tqdm(
      total=num_photos, desc='mapping', unit='image', disable=not progress, leave=False) as bar:
    reconstructions = pycolmap.incremental_mapping(
        database, image_dir, sparse_dir, options=options,
        initial_image_pair_callback=lambda: bar.update(2), next_image_callback=bar.update)
    models = {int(k): frozenset(r.images[i].name for i in r.reg_image_ids())
              for k, r in reconstructions.items()}
    points = {int(k): r.num_points3D() for k, r in reconstructions.items()}
    parts.append(', '.join(f'model {k}: {len(v)} images, {points[k]} points'
                           for k, v in sorted(models.items())) or 'no model')
  return models


def run_colmap(scene_dir, names, matcher, camera_model, log, progress=True, verbose=False):
  """Features, matching, mapping and undistortion of scene_dir/images/`names` in scene_dir/colmap;
  the photos COLMAP leaves out are moved to scene_dir/unregistered. Returns (the undistorted
  model folder, registered names, moved names)."""
  pycolmap = _import_pycolmap(scene_dir)
  image_dir, work = os.path.join(scene_dir, 'images'), os.path.join(scene_dir, 'colmap')
  database, sparse_dir = os.path.join(work, 'database.db'), os.path.join(work, 'sparse')
  undistorted = os.path.join(work, 'undistorted')
  os.makedirs(work, exist_ok=True)
  with _colmap_log(pycolmap, verbose):
    _features(pycolmap, database, image_dir, names, camera_model, log)
    _matching(pycolmap, database, matcher, len(names), log)
    models = _mapping(pycolmap, database, image_dir, sparse_dir, len(names), log, progress)
    best = main_model(models, image_dir)
    moved = move_unregistered(image_dir, names, models[best],
                              os.path.join(scene_dir, 'unregistered'))
    log(f'registered: {len(models[best])} of {len(names)} photos' + (
        f'; moved the other {len(moved)} to {os.path.join(scene_dir, "unregistered")}: '
        f'{", ".join(moved)}' if moved else ''))
    with _stage(log, 'undistortion') as parts:
      pycolmap.undistort_images(undistorted, os.path.join(sparse_dir, str(best)), image_dir,
                                output_type='COLMAP')
      parts.append(f'{len(models[best])} images to a PINHOLE camera in {undistorted}')
  return os.path.join(undistorted, 'sparse'), tuple(sorted(models[best])), moved


def _check_factors(factors):
  factors = tuple(sorted({int(f) for f in factors}))
  if not factors or factors[0] < 2:
    raise errors.ConfigError(f'factors {factors}; each must be an integer >= 2 (images/ holds '
                             'the photos themselves)')
  return factors


def process(scene_dir, matcher='auto', camera_model='SIMPLE_RADIAL', factors=DEFAULT_FACTORS,
            overwrite=False, log=print, progress=True, verbose=False):
  """Turns scene_dir/images/ into an LLFF scene folder (module doc); returns its `Result`."""
  factors = _check_factors(factors)
  image_dir = os.path.join(scene_dir, 'images')
  names = list_photos(image_dir)
  matcher = choose_matcher(len(names), matcher)
  _import_pycolmap(scene_dir)  # before anything is removed or decoded
  clear_outputs(scene_dir, factors, overwrite)
  with _stage(log, 'photos') as parts:
    h, w = check_photos(image_dir, names, progress)
    parts.append(f'{len(names)} in {image_dir}, {w}x{h}')
  model_dir, registered, moved = run_colmap(scene_dir, names, matcher, camera_model, log,
                                            progress, verbose)
  try:
    model, crop = cropped_model(colmap.read_model(model_dir), factors[-1])
    conversion = colmap_llff.convert(model)
  except colmap.ColmapError as e:
    raise DatasetError(f'{e} (in {scene_dir}/colmap: run again with --overwrite, or convert '
                       'by hand with scripts.colmap_to_llff)') from e
  if conversion.names != registered:
    raise DatasetError(f'{model_dir}: the undistorted model holds other images than the '
                       'registered ones; run again with --overwrite')
  with _stage(log, 'downsampling') as parts:
    source = os.path.join(os.path.dirname(model_dir), 'images')
    folders = write_downsampled(source, registered, scene_dir, crop, factors, progress)
    parts.append(', '.join(f'{os.path.basename(f)}/ {crop[3] // k}x{crop[2] // k}'
                           for f, k in zip(folders, factors)) + f' of {len(registered)} images')
  poses_path = os.path.join(scene_dir, 'poses_bounds.npy')
  np.save(poses_path, conversion.poses_bounds)
  table = conversion.poses_bounds
  log(f'poses: {poses_path}, {len(table)} rows, focal {table[0, 14]:.1f} px at {crop[3]}x'
      f'{crop[2]}, near {table[:, 15].min():.3g} .. far {table[:, 16].max():.3g}')
  return Result(registered, moved, poses_path, folders, tuple(conversion.warnings))


def train_command(scene_dir):
  """The train.py command line of the 3-view FreeNeRF config on a processed scene folder."""
  name = os.path.basename(os.path.normpath(scene_dir))
  return (f'python train.py --gin_configs configs/llff_3_freenerf.gin --gin_bindings '
          f'"Config.data_dir = \'{scene_dir}\'" '
          f'"Config.checkpoint_dir = \'runs/{name}_3_freenerf\'"')
