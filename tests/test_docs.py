"""README documents exactly the table columns defined in umbrella.tables."""
from pathlib import Path

from umbrella.tables import FIT_COLUMNS, RUN_COLUMNS, SUMMARY_KEYS, SUMMARY_STATS, markdown_table

README = (Path(__file__).resolve().parents[1] / "README.md").read_text()


def test_readme_lists_the_run_and_fit_columns():
    assert markdown_table(RUN_COLUMNS) in README
    assert markdown_table(FIT_COLUMNS) in README


def test_readme_lists_the_summary_columns():
    for name in (*SUMMARY_KEYS, *SUMMARY_STATS):
        assert name in README, name
