"""The one Table I row definition: report.md and table1.md render the same rows from it."""
from stages.captioning import table1
from stages.captioning.table1 import ROWS, best, metric_rows


def test_best_marks_ties_and_direction():
    assert best([0.5, 0.7, 0.7], 3, higher=True) == {1, 2}
    assert best([3.0, 2.0, None], 1, higher=False) == {1}
    assert best([0.5], 3, higher=True) == set()              # one value: nothing to beat


def test_rows_bold_the_best_model_never_the_prior():
    a = {"f1": 0.5, "range_mae": 9.0}
    b = {"f1": 0.6, "range_mae": 7.0}
    prior = {"f1": 0.9, "range_mae": 1.0}
    rows = metric_rows([a, b], [prior])
    assert len(rows) == len(ROWS)
    assert rows[0] == "| Class F1 | 0.500 | **0.600** | 0.900 |"
    assert rows[3] == "| Range MAE (m) | 9.0 | **7.0** | 1.0 |"      # lower is better
    assert rows[1] == "| Precision | — | — | — |"


def test_rows_carry_cis_for_the_score_report():
    rows = metric_rows([{"f1": 0.5}], [{"f1": 0.4}], cis=[{"f1": [0.41, 0.59]}])
    assert rows[0] == "| Class F1 | 0.500 [0.410, 0.590] | 0.400 |"


def test_both_tables_use_the_one_row_definition():
    import pipeline.table
    import stages.captioning.report as report
    assert report.metric_rows is table1.metric_rows is pipeline.table.metric_rows
    assert not hasattr(pipeline.table, "ROWS") and not hasattr(report, "ROWS")
