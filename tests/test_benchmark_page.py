"""docs/benchmark.md is what scenarios/benchmark_page.py writes from the benchmark's JSON."""
from __future__ import annotations

import json
from pathlib import Path

from rigidfmu_scenarios.measure import benchmark_page

ROOT = Path(__file__).resolve().parents[1]

SAMPLE = {
    "machine": {"platform": "Linux-x86_64-test", "python": "3.11.7", "cpus": 2, "date": "2026-01-02 03:04"},
    "run": {"quick": False, "argv": ["--only", "coupling", "memory", "sweep", "cosim", "--out", "x.json"]},
    "coupling": {"Satellite": {"us_per_step": 20.94, "trivial_us_per_step": 18.2, "ratio": 1.1505,
                               "target": 2.0, "passed": True, "samples": [20.9], "trivial_samples": [18.2]}},
    "memory": {"Spinner": {"rss_before_kib": 1000, "rss_after_kib": 1004, "steps": 1000000,
                           "growth_kib": 4, "target_kib": 1024, "passed": True}},
    "sweep": {"n_runs": 32, "t_1_worker": 3.6, "t_2_workers": 1.98, "speedup": 1.818, "target": 1.7,
              "passed": True},
    "cosim": {"rows": [{"case": "plain cube", "dt": 0.001, "us_per_step": 22.1, "trivial_us_per_step": 19.2,
                        "ratio": 1.151, "target": 1.2, "passed": True},
                       {"case": "spin motor", "dt": 0.1, "us_per_step": 244.0, "trivial_us_per_step": 19.2,
                        "ratio": 12.7}],
              "passed": True},
}


def test_the_page_states_the_run_and_every_figure_of_the_json():
    page = benchmark_page.render(SAMPLE)
    assert ("Figures of the run of 2026-01-02 03:04 on Linux-x86_64-test, 2 CPUs, Python 3.11.7; full mode; "
            "command `python3 dev.py bench --only coupling memory sweep cosim`.") in page
    assert "| Satellite | 20.9 µs | 18.2 µs | 1.15× | ≤ 2× | PASS |" in page
    assert "| Spinner | 1,000,000 | +4 KiB | < 1,024 KiB | PASS |" in page
    assert "| 32 | 3.6 s | 1.98 s | 1.82× | ≥ 1.7× | PASS |" in page
    assert "| plain cube | 0.001 s | 22.1 µs | 19.2 µs | 1.15× | ≤ 1.2× | PASS |" in page
    assert "| spin motor | 0.1 s | 244 µs | 19.2 µs | 12.70× |  | reported only |" in page
    assert "Targets not in this run: long_horizon, spinner, growth, peers" in page


def test_a_failed_target_and_a_quick_run_say_so():
    sample = json.loads(json.dumps(SAMPLE))
    sample["coupling"]["Satellite"].update(ratio=2.5, passed=False)
    sample["run"]["quick"] = True
    page = benchmark_page.render(sample)
    assert "| 2.50× | ≤ 2× | FAIL |" in page
    assert "quick mode" in page
    sample["machine"].update(load_average=[7.25, 6.0, 5.0], load_average_end=[3.0, 2.0, 1.0])
    assert "2 CPUs, load average 7.2 at the start and 3.0 at the end, Python" in benchmark_page.render(sample)


def test_the_page_is_generated_from_its_json():
    data = json.loads((ROOT / "docs" / "benchmark.json").read_text())
    assert (ROOT / "docs" / "benchmark.md").read_text() == benchmark_page.render(data), (
        f"run: .venv/bin/python -m {benchmark_page.MODULE} results/benchmark.json")


def test_the_command_writes_the_page_and_keeps_its_json(tmp_path):
    source = tmp_path / "benchmark.json"
    source.write_text(json.dumps(SAMPLE))
    assert benchmark_page.main([str(source), "--out", str(tmp_path / "docs" / "benchmark.md")]) == 0
    assert (tmp_path / "docs" / "benchmark.md").read_text() == benchmark_page.render(SAMPLE)
    assert json.loads((tmp_path / "docs" / "benchmark.json").read_text()) == SAMPLE
