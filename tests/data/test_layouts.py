"""The run, cache and eval folder layouts: their file names are what existing run folders, caches and
evaluations hold, so they stay as they are."""

from __future__ import annotations

from rgbtrack.data.layouts import CACHE_PATHS, EVAL_PATHS, RUN_PATHS, as_glob, train_cache_dir


def test_the_file_names_of_runs_caches_and_evaluations_stay(tmp_path):
    run = {k: RUN_PATHS[k].format(step=42) for k in RUN_PATHS}
    assert run == {"checkpoints": "checkpoints", "checkpoint": "checkpoints/step_0000042.pt",
                   "last": "checkpoints/last.pt", "best": "checkpoints/best.pt", "tb": "tb", "bundle": "bundle.pt"}
    assert train_cache_dir(tmp_path, "seg_ab12") == tmp_path / "rgbtrack_cache" / "seg_ab12"
    assert (CACHE_PATHS["meta"], CACHE_PATHS["chunk"].format(chunk=3)) == ("meta.json", "chunk_00003.npz")
    assert EVAL_PATHS["metrics"] == "metrics.json"
    assert EVAL_PATHS["table_md"].format(name="tracking") == "table_tracking.md"
    assert EVAL_PATHS["plot"].format(method="rgbtrack", seq="000000") == "plots/rgbtrack_000000.png"


def test_a_template_as_glob_finds_the_files_it_names(tmp_path):
    assert as_glob(RUN_PATHS["checkpoint"]) == "checkpoints/step_*.pt"
    for s in (3, 10):
        p = tmp_path / RUN_PATHS["checkpoint"].format(step=s)
        p.parent.mkdir(exist_ok=True)
        p.touch()
    (tmp_path / RUN_PATHS["last"]).touch()
    assert [p.name for p in sorted(tmp_path.glob(as_glob(RUN_PATHS["checkpoint"])))] == [
        "step_0000003.pt", "step_0000010.pt"]
