"""The accuracy-vs-time study (scripts/study.py, scripts/study_report.py).

plan          what runs (knobs, scale, the grid) and the gin files and bindings of each
run           trains and scores the grid, resumable; points.csv and the progress record
report_data   typed points and the run selection of each comparison
report_compare the numbers behind the sentences: knob comparisons, seed spreads
report_plots  the PNG figures (matplotlib)
report_long   the long tier's report and figure
report_text   results.md and headlines.json: sections, tables and sentences
"""
