"""Many runs: the state of a run folder (run_status), the paper tables (tables), Slurm array jobs
(slurm) and the accuracy-vs-time study (study/).

May import: internal.core, internal.geometry, internal.data, internal.config, internal.run.
"""
