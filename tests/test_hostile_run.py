"""Hostile and damaged input on the pipeline side (issue 10): names from recordings never choose
where a file goes, one unusable procedure never stops its task's training, known bad files are
skipped, a busy data root is refused before Prefect starts, and a folder of mutants ends with
exit 0 and every file accounted for."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from conftest import TEST_RATE_HZ, sql_rows

HOSTILE_TASKS = ("../../../../X/ESC", "sut'uring; DROP TABLE procedures;--")


def tree(root: Path, skip: tuple[Path, ...] = ()) -> set[str]:
    """Every file and folder under ``root`` (relative), leaving out the ``skip`` subtrees."""
    out = set()
    for dirpath, dirnames, filenames in os.walk(root):
        here = Path(dirpath)
        dirnames[:] = [d for d in dirnames if here / d not in skip]
        out |= {str((here / n).relative_to(root)) for n in dirnames + filenames}
    return out


def _write_demos(folder: Path, task_as: str, sim_task: str, n: int, seed: int) -> list[Path]:
    from ingest.writer import write_demo
    from tsc.synthetic import simulate_task

    paths = []
    for i, demo in enumerate(simulate_task(sim_task, n, seed=seed)):
        demo.task = task_as
        demo.procedure_id = f"{sim_task}_{seed}_{i}"
        paths.append(write_demo(folder / f"{demo.procedure_id}.mcap", demo, seed=seed + i))
    return paths


@pytest.mark.slow
def test_hostile_task_names_write_nothing_outside_the_data_root(prefect_harness, tmp_path):
    from flows import cli

    rec = tmp_path / "rec"
    for k, task in enumerate(HOSTILE_TASKS):
        _write_demos(rec, task, ("suturing", "circle_cutting")[k], 3, seed=20 + 10 * k)
    data = tmp_path / "a" / "b" / "c" / "d" / "data"
    data.parent.mkdir(parents=True)
    before = tree(tmp_path)
    code = cli.main(["run", str(rec), "--data", str(data), "--rate-hz", str(TEST_RATE_HZ)])
    assert code == cli.EXIT_OK
    assert tree(tmp_path, skip=(data,)) == before  # nothing new outside --data
    assert sorted(r[0] for r in sql_rows(data, "SELECT DISTINCT task FROM procedures")) == \
        sorted(HOSTILE_TASKS)
    models = sql_rows(data, "SELECT task, model_id FROM models WHERE is_current ORDER BY task")
    assert sorted(t for t, _ in models) == sorted(HOSTILE_TASKS)  # both retrained, text kept

    from flows.artifacts import load_model, model_path

    for task, model_id in models:
        path = model_path(data, task, model_id)
        assert path.resolve().is_relative_to((data / "models").resolve())
        assert load_model(path)["task"] == task
