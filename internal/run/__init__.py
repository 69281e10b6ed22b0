"""One run, from a Config: experiment set-up (experiment), the train step (train_utils) and loop
(training), checkpoints, the training clock, the run lock, stop signals, the skipped-update guard,
evaluation, whole-image renders (render_utils), videos, logs (logging_utils), what train.py tells
the user (banner) and how a script ends on an error (cli).

May import: internal.core, internal.geometry, internal.data, internal.config.
"""
