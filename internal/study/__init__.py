"""The accuracy-vs-time study (scripts/study.py, scripts/study_report.py).

plan          what runs (knobs, scale, the grid) and the gin files and bindings of each
run           trains and scores the grid, resumable; points.csv and the progress record
report_data   typed points, run selection per comparison, the numbers behind the sentences
report_plots  the PNG figures (matplotlib)
report_text   results.md and headlines.json: sections, tables and sentences
"""
