"""Tests of internal/data/batching.py: flat ray datasets, seeded batch sampling and prefetching."""
import jax
import numpy as np
import pytest

from internal.data import batching
from internal.data import blender
from internal.data.synthetic import scenes
from internal.data.synthetic import writers
from internal.data import views as views_lib


@pytest.fixture(scope='module')
def train_views(tmp_path_factory):
  """The 9 train views of a 32x32 spheres scene."""
  out = str(tmp_path_factory.mktemp('spheres9'))
  writers.write_scene(scenes.get_scene('spheres'), out, 32, num_train=9, num_val=1, num_test=1)
  return blender.load_blender(out, 'train')


@pytest.fixture(scope='module')
def ray_dataset(train_views):
  return batching.RayDataset.from_views(train_views)


def test_ray_dataset_is_flat_and_row_major(train_views, ray_dataset):
  views = train_views
  assert ray_dataset.rays.origins.shape == (9 * 32 * 32, 3)
  assert ray_dataset.rgb.shape == (9 * 32 * 32, 3)
  k, i, j = 4, 7, 19
  row = k * 32 * 32 + i * 32 + j
  rays = views_lib.image_rays(views, k)
  np.testing.assert_array_equal(ray_dataset.rays.directions[row], rays.directions[i, j])
  np.testing.assert_array_equal(ray_dataset.rgb[row], views.images[k, i, j])


@pytest.mark.parametrize('mode', batching.BATCHING_MODES)
def test_batches_have_exactly_batch_size_rays(ray_dataset, mode):
  sampler = batching.BatchSampler(ray_dataset, 333, mode=mode, seed=0)
  for _ in range(3):
    batch = next(sampler)
    leaves = jax.tree.leaves(batch)
    assert len(leaves) == 8
    assert all(leaf.shape[0] == 333 and isinstance(leaf, np.ndarray) for leaf in leaves)


def test_single_image_batches_come_from_one_image(ray_dataset):
  single = batching.BatchSampler(ray_dataset, 256, mode='single_image', seed=1)
  images = set()
  for _ in range(20):
    indices = single.sample_indices()
    owners = np.unique(indices // ray_dataset.pixels_per_image)
    assert len(owners) == 1
    images.add(int(owners[0]))
    batch = ray_dataset.gather(indices)
    assert len(np.unique(batch.rays.origins, axis=0)) == 1  # one camera position
  assert len(images) > 3
  every = batching.BatchSampler(ray_dataset, 256, mode='all_images', seed=1)
  assert len(np.unique(every.sample_indices() // ray_dataset.pixels_per_image)) > 3


def test_sampler_is_seeded(ray_dataset):
  a = [batching.BatchSampler(ray_dataset, 64, seed=5).sample_indices() for _ in range(2)]
  np.testing.assert_array_equal(a[0], a[1])
  other = batching.BatchSampler(ray_dataset, 64, seed=6).sample_indices()
  assert not np.array_equal(a[0], other)
  with pytest.raises(ValueError, match='mode'):
    batching.BatchSampler(ray_dataset, 64, mode='patches')


def test_prefetch_yields_the_plain_sequence(ray_dataset):
  plain = batching.BatchSampler(ray_dataset, 128, seed=3)
  expected = [next(plain) for _ in range(12)]
  source = batching.BatchSampler(ray_dataset, 128, seed=3)
  with batching.prefetch(source, depth=2) as batches:
    got = [next(batches) for _ in range(12)]
  for a, b in zip(expected, got):
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
      np.testing.assert_array_equal(x, y)


def test_prefetch_applies_put_fn_and_ends(ray_dataset):
  sampler = batching.BatchSampler(ray_dataset, 16, seed=0)
  items = [next(sampler) for _ in range(3)]
  got = list(batching.prefetch(items, depth=3, put_fn=jax.device_put))
  assert len(got) == 3
  assert all(isinstance(leaf, jax.Array) for leaf in jax.tree.leaves(got[0]))
  np.testing.assert_array_equal(np.asarray(got[2].rgb), items[2].rgb)


def test_prefetch_reraises_source_errors():
  def broken():
    yield 1
    raise RuntimeError('source failed')
  batches = batching.prefetch(broken())
  assert next(batches) == 1
  with pytest.raises(RuntimeError, match='source failed'):
    next(batches)
  with pytest.raises(StopIteration):
    next(batches)


def test_prefetch_close_stops_an_endless_source(ray_dataset):
  batches = batching.prefetch(batching.BatchSampler(ray_dataset, 8), depth=2)
  next(batches)
  batches.close()
  assert not batches._thread.is_alive()  # pylint: disable=protected-access
