"""eval.report: the docs' generated tables match docs/results, and follow its changes."""

import json
import shutil
from pathlib import Path

import pytest

from eval.reports import report, report_tables, results_files
from eval.loop.metrics import Episode, summarize
from tests.cli_checks import assert_one_line_error

ROOT = Path(__file__).resolve().parents[2]
HEADLINE_FILE = "nerp_gpu_3x500_256x192.json"


def _copy_docs(tmp_path: Path) -> Path:
    """README.md and docs/ (pages and results) copied under tmp_path; returns the copy's root."""
    tmp_path.mkdir(parents=True, exist_ok=True)
    shutil.copy(ROOT / "README.md", tmp_path / "README.md")
    (tmp_path / "docs").mkdir()
    for page in (ROOT / "docs").glob("*.md"):
        shutil.copy(page, tmp_path / "docs" / page.name)
    shutil.copytree(ROOT / results_files.RESULTS_DIR, tmp_path / results_files.RESULTS_DIR)
    return tmp_path


def test_committed_docs_match_the_results_files():
    assert report.regenerate(ROOT, check=True) == []


def test_committed_results_files_say_when_where_and_how():
    files = results_files.load_results(ROOT / results_files.RESULTS_DIR)
    assert files, "docs/results holds no results files"
    missing = results_files.NOT_RECORDED
    for f in files.values():
        assert f.measured_on != missing and f.device != missing, f.name
        assert f.command or f.source, f.name


def test_every_block_is_used_and_reads_existing_files():
    files = results_files.load_results(ROOT / results_files.RESULTS_DIR)
    text = "".join(p.read_text() for p in report.doc_paths(ROOT))
    for name, block in report.BLOCKS.items():
        assert f"<!-- results:{name} -->" in text, name
        assert set(block.files()) <= set(files), name


def test_a_changed_number_changes_the_table(tmp_path):
    root = _copy_docs(tmp_path)
    path = root / results_files.RESULTS_DIR / HEADLINE_FILE
    data = json.loads(path.read_text())
    data["summary"]["nerp/5"]["success_rate_5mm"] = [42.0, 0.09]
    path.write_text(json.dumps(data))
    stale = report.regenerate(root, check=True)
    assert "README.md: results:headline" in stale
    assert "docs/results.md: results:headline" in stale
    assert "42 +- 0.09 %" not in (root / "README.md").read_text()  # check writes nothing
    assert report.regenerate(root) == stale
    row = "| NeRP (`gpu` preset) | 5 | 3 x 500 | 42 +- 0.09 % |"
    assert row in (root / "README.md").read_text()
    assert report.regenerate(root, check=True) == []
    assert report.main(["--root", str(root), "--check"]) == 0


def test_check_exit_code_names_the_stale_block(tmp_path, capsys):
    root = _copy_docs(tmp_path)
    readme = root / "README.md"
    readme.write_text(readme.read_text().replace("| 6.65 |", "| 6.00 |", 1))
    assert report.main(["--root", str(root), "--check"]) == 1
    assert "README.md: results:headline" in capsys.readouterr().out


@pytest.mark.parametrize("content, problem", [
    ('{"summary": {"nerp/5": ', "is not valid JSON"),
    ('{"summary": {"nerp/5": {"episodes": 10, "seeds": [0]}}}', '"success_rate_5mm" is missing'),
    ('{"summary": {"nerp/5": {"episodes": 10, "seeds": [0], "success_rate_5mm": 97}}}',
     "must be [mean, std]"),
    ('{"summary": {"nerp": {}}}', '"planner/objects"'),
    ('{"columns": ["a", "b"], "rows": [["1"]]}', "row 0"),
    ('[1, 2]', "one JSON object"),
])
def test_malformed_results_file_names_the_file(tmp_path, capsys, content, problem):
    root = _copy_docs(tmp_path)
    bad = root / results_files.RESULTS_DIR / "broken_run.json"
    bad.write_text(content)
    with pytest.raises(results_files.ReportError, match="broken_run.json") as err:
        report.regenerate(root, check=True)
    assert problem in str(err.value)
    assert report.main(["--root", str(root), "--check"]) == 2
    assert "broken_run.json" in capsys.readouterr().err


def test_missing_file_and_unclosed_block_are_named(tmp_path):
    root = _copy_docs(tmp_path)
    (root / results_files.RESULTS_DIR / HEADLINE_FILE).unlink()
    with pytest.raises(results_files.ReportError, match=HEADLINE_FILE):
        report.regenerate(root, check=True)
    root = _copy_docs(tmp_path / "again")
    page = root / "docs" / "suites.md"
    page.write_text(page.read_text() + "\n<!-- results:sweep -->\n")
    with pytest.raises(results_files.ReportError, match="suites.md.*results:sweep"):
        report.regenerate(root, check=True)


def test_an_evaluate_summary_drops_in(tmp_path):
    """A summary.json shaped as eval.loop.evaluate writes it renders without any edit."""
    episodes = [Episode("nerp", s, i, 5, 7, 7, 0.001 if i else 0.05, 0.003, 2.0,
                        None if i else "budget_spent", device="gpu: NVIDIA H100")
                for s in (0, 1, 2) for i in range(4)]
    summary = {"nerp/5": {**summarize(episodes), "devices": ["gpu: NVIDIA H100"]}}
    path = tmp_path / "run.json"
    path.write_text(json.dumps({"config": {}, "summary": summary,
                                "summary_device": "gpu: NVIDIA H100"}))
    run = results_files.load_result(path)
    assert run.kind == "eval" and run.device == "gpu: NVIDIA H100"
    table = report_tables.EvalTable(rows=(report_tables.Row("NeRP", "run", "nerp/5"),),
                             columns=("problems", "success", "steps", "failures"))
    text = table.render({"run": run})
    assert "| NeRP | 3 x 4 | 75 % | 7.00 | 3 budget_spent |" in text
    assert "`docs/results/run.json` (not recorded, gpu: NVIDIA H100)" in text


@pytest.mark.parametrize("argv, flag", [(["--root", "/no/such/folder"], "--root")])
def test_a_bad_flag_is_one_line_naming_it_and_status_2(argv, flag, capsys):
    assert_one_line_error(report.main, argv, capsys, flag)
