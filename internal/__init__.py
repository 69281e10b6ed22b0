"""The FreeNeRF library, in layers that follow the data flow; a layer imports only the layers
before it (tests/architecture_test.py checks each package's `May import` line against LAYERS and
against every import in it).

core         the numerics: encodings, frequency masks, sampling, rendering, losses, schedules,
             the models, metrics, sharding helpers, and the library's typed errors
geometry     cameras, rays, camera paths, random unobserved poses
data         image files, the Blender / DTU / LLFF loaders, COLMAP, data checks, batches, the
             synthetic scene generator, your photos
config       the Config dataclass, gin set-up, validation, saved configs, the settings reference
run          one run: experiment set-up, train step and loop, checkpoints, clock, lock, stop
             signals, evaluation, whole-image renders, videos, logs, the scripts' error exits
experiments  many runs: run folders' state, the paper tables, Slurm, the accuracy-vs-time study
"""
import logging
import os

LAYERS = ('core', 'geometry', 'data', 'config', 'run', 'experiments')
# The project folder (configs/, the view splits), whatever the working directory.
PROJECT_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# The library logs through logging.getLogger(__name__) and shows nothing unless its user (or a
# command, internal/run/cli.py) configures logging: no `lastResort` lines on stderr.
logging.getLogger('internal').addHandler(logging.NullHandler())
