"""One run, from a Config: experiment set-up (experiment), the one adapter from a Config to the
numbers of the step (train_settings), the train step (train_utils) and loop (training),
checkpoints, the training clock, the run lock, stop signals, the skipped-update guard, evaluation,
whole-image renders (render_utils), videos, TensorBoard logs (logging_utils), what train.py tells
the user (banner), and the command-line helper every command goes through (cli: its parser, its
output lines from the library's logging, its one-line errors and exit statuses).

May import: internal.core, internal.geometry, internal.data, internal.config.
"""
