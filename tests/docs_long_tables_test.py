"""docs/accuracy_vs_time.md quotes the long tier's tables from the generated
docs/accuracy_vs_time/long/results.md: every quoted table (one whose header row is a header row
of results.md) must have exactly the generated rows, so a regenerated report and a stale doc
cannot drift apart unnoticed."""
import os

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DOC = os.path.join(ROOT, 'docs', 'accuracy_vs_time.md')
RESULTS = os.path.join(ROOT, 'docs', 'accuracy_vs_time', 'long', 'results.md')


def markdown_tables(text):
  """{header row: [body rows]} of every pipe table in a markdown text (rows stripped)."""
  tables, header, rows = {}, None, []
  for line in text.splitlines() + ['']:
    line = line.strip()
    if line.startswith('|'):
      if header is None:
        header = line
      elif not set(line) <= set('|-: '):
        rows.append(line)
    elif header is not None:
      tables[header] = rows
      header, rows = None, []
  return tables


def _read(path):
  with open(path) as f:
    return f.read()


def test_markdown_tables_reads_header_and_rows():
  text = 'intro\n| a | b |\n|---|---|\n| 1 | 2 |\n| 3 | 4 |\n\n| c |\n|---|\n| 5 |\n'
  assert markdown_tables(text) == {'| a | b |': ['| 1 | 2 |', '| 3 | 4 |'], '| c |': ['| 5 |']}


def test_doc_quotes_the_main_and_knob_tables():
  quoted = set(markdown_tables(_read(DOC))) & set(markdown_tables(_read(RESULTS)))
  assert any(h.startswith('| Scene | Method |') for h in quoted), quoted
  assert any(h.startswith('| Setting |') for h in quoted), quoted


@pytest.mark.parametrize('header', sorted(set(markdown_tables(_read(DOC)))
                                          & set(markdown_tables(_read(RESULTS)))))
def test_quoted_table_equals_the_generated_one(header):
  assert markdown_tables(_read(DOC))[header] == markdown_tables(_read(RESULTS))[header], (
      'docs/accuracy_vs_time.md quotes a stale long-tier table; paste it again from '
      'docs/accuracy_vs_time/long/results.md')
