"""Many runs: the state of a run folder and the one atomic JSON writer (run_status), the runs of
a paper table (reproduce_plan) and their runner (reproduce_runner), the paper tables (tables),
Slurm array jobs (slurm) and the accuracy-vs-time study (study/).

May import: internal.core, internal.geometry, internal.data, internal.config, internal.run.
"""
