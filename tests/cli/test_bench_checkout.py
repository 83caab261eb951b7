"""fg_rfid.bench: ``fg-rfid bench`` finds the checkout whose comparisons it runs."""

import json
from pathlib import Path

import pytest

from fg_rfid.bench import BENCH_ENTRY, find_checkout, run_bench
from fg_rfid.errors import CheckoutError
from tests.cli_helpers import assert_clean_error, run_cli


def _checkout(root: Path) -> Path:
    (root / BENCH_ENTRY).parent.mkdir(parents=True)
    (root / BENCH_ENTRY).write_text("")
    return root


def test_the_checkout_is_found_upward_from_the_current_directory(tmp_path):
    root = _checkout(tmp_path / "repo")
    deep = root / "data" / "recordings"
    deep.mkdir(parents=True)
    elsewhere = tmp_path / "site-packages" / "fg_rfid"
    elsewhere.mkdir(parents=True)
    assert find_checkout(deep, elsewhere) == root.resolve()


def test_an_editable_install_is_found_next_to_its_package(tmp_path):
    root = _checkout(tmp_path / "repo")
    outside = tmp_path / "somewhere"
    outside.mkdir()
    assert find_checkout(outside, root / "fg_rfid") == root.resolve()


def test_without_a_checkout_the_error_says_where_to_run_it(tmp_path):
    (tmp_path / "fg_rfid").mkdir()
    with pytest.raises(CheckoutError, match="run it from the checkout"):
        find_checkout(tmp_path, tmp_path / "fg_rfid")


def test_the_cli_reports_a_bad_bench_option_in_one_line():
    line = assert_clean_error(run_cli("bench", "--workers", "two"))
    assert "--workers" in line


def test_bench_runs_the_checkouts_comparisons_with_the_same_arguments(tmp_path):
    root = tmp_path / "repo"
    (root / "comparisons").mkdir(parents=True)
    (root / "comparisons" / "__init__.py").write_text("")
    # a stand-in for the comparisons: records its arguments and where it runs, exits 3
    (root / BENCH_ENTRY).write_text(
        "import json, os, sys\n"
        "json.dump({'argv': sys.argv[1:], 'cwd': os.getcwd()}, open('called.json', 'w'))\n"
        "sys.exit(3)\n"
    )
    status = run_bench(quick=True, out="results", workers=1, start=root)
    assert status == 3
    called = json.loads((root / "called.json").read_text())
    assert called == {"argv": ["--quick", "--out", str(Path("results").resolve()), "--workers", "1"],
                      "cwd": str(root.resolve())}
