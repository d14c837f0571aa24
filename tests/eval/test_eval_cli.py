"""``python -m rgbtrack.eval``: metrics of known perturbations of the ground truth, tables, plots, layouts, errors."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from rgbtrack.data.bop import BopDataset
from rgbtrack.data.layouts import LayoutError, TrackOutput, read_pose, write_pose
from rgbtrack.eval.sequences import find_methods, frames_to_recover, occlusion_runs
from tests.conftest import refused, run_cli

SHIFT_M = 0.0105  # off the 1 mm AUC grid, under 0.1 x the box's 114 mm diameter
DROPPED = (3, 4, 5)  # frames without a pose file
NAN_FRAME = 7  # a frame whose pose file holds NaN
ROT_DEG = 5.0
LATE = 3  # frames the "late" method needs after the last full occlusion


@pytest.fixture(scope="module")
def gen(sequence_data):
    """gen_data's sequence output of the box: sequences/000000 (44 frames, 160x120) and the BOP copy test/."""
    return sequence_data("small_box")


def _gt_poses(gen) -> list[np.ndarray]:
    d = gen / "sequences" / "000000" / "annotated_poses"
    return [read_pose(p) for p in sorted(d.glob("*.txt"))]


def _rot_z(deg: float) -> np.ndarray:
    a = np.radians(deg)
    T = np.eye(4)
    T[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    return T


@pytest.fixture(scope="module")
def runs(gen):
    """Visibility runs of the sequence: [(start, end)] of its full occlusions."""
    ds = BopDataset(gen, "test")
    vis = np.array([ds.gt_info(0, i)[0].visib_fract for i in ds.im_ids(0)])
    r = occlusion_runs(vis)
    assert r and r[-1][1] + LATE < len(vis), "the small scene should have a full occlusion before its end"
    return r


@pytest.fixture(scope="module")
def pred(gen, runs, tmp_path_factory):
    """pred/METHOD/000000/ob_in_cam for three perturbations of the ground truth.

    shift: +SHIFT_M on x in every frame, DROPPED frames missing, NAN_FRAME NaN; a track_log.csv.
    rot:   rotated by ROT_DEG about the object's z axis; a scale.json.
    late:  exact, but 5 cm off for LATE frames after the last full occlusion.
    """
    root = tmp_path_factory.mktemp("eval_pred")
    gts = _gt_poses(gen)
    last_end = runs[-1][1]
    for method in ("shift", "rot", "late"):
        d = root / method / "000000" / "ob_in_cam"
        d.mkdir(parents=True)
        for i, G in enumerate(gts):
            T = G.copy()
            if method == "shift":
                if i in DROPPED:
                    continue
                T[0, 3] += SHIFT_M
            elif method == "rot":
                T = G @ _rot_z(ROT_DEG)
            elif last_end <= i < last_end + LATE:
                T[2, 3] += 0.05
            if method == "shift" and i == NAN_FRAME:
                (d / f"{i:06d}.txt").write_text("nan " * 4 + "\n" + "0 1 0 0\n0 0 1 0\n0 0 0 1\n")
            else:
                write_pose(d / f"{i:06d}.txt", T)
    states = ["tracking"] * len(gts)
    states[10:14] = ["lost"] * 4
    states[14:16] = ["recovering"] * 2
    (root / "shift" / "000000" / "track_log.csv").write_text(
        "frame,im_id,state,predicted,score,mask_area,center_px,area_gap,reasons,seconds\n"
        + "".join(f"{i},{i},{s},0,,100,,,,0.01\n" for i, s in enumerate(states)))
    (root / "rot" / "000000" / "scale.json").write_text(json.dumps({"true_scale": 1.0, "recovered_scale": 1.1}))
    return root


@pytest.fixture(scope="module")
def evaluated(gen, pred, tmp_path_factory):
    out = tmp_path_factory.mktemp("eval_out")
    proc = run_cli("eval", f"pred={pred}", f"gt={gen}", f"out={out}")
    return out, json.loads(out.joinpath("metrics.json").read_text()), proc


def test_known_perturbations_give_known_metrics(evaluated):
    _, m, proc = evaluated
    assert set(m["methods"]) == {"shift", "rot", "late"}
    s = m["methods"]["shift"]["sequences"]["000000"]
    n, lost = s["frames"], len(DROPPED) + 1
    assert n == 44 and s["missing"] == lost
    assert s["t_err_m"] == pytest.approx(SHIFT_M, abs=1e-9)
    assert s["r_err_deg"] == pytest.approx(0.0, abs=1e-5)
    assert s["recall"] == pytest.approx((n - lost) / n)
    # every posed frame has ADD = SHIFT_M (a translation moves every model point by it): the trapezoid AUC
    # is 1 - (SHIFT_M rounded up to the grid - half a step) / 0.1 on those frames; ADD-S on the surface
    # sample is less (points slide along the faces parallel to the shift), yet above 0
    assert s["add_auc"] == pytest.approx(0.895 * (n - lost) / n, abs=1e-6)
    assert s["add_auc"] + 0.01 < s["adds_auc"] < (n - lost) / n - 0.01
    assert s["add_auc_vocap"] == pytest.approx((1 - SHIFT_M / 0.1) * (n - lost) / n, abs=0.01)
    r = m["methods"]["rot"]["sequences"]["000000"]
    assert r["missing"] == 0 and r["t_err_m"] == pytest.approx(0.0, abs=1e-9)
    assert r["r_err_deg"] == pytest.approx(ROT_DEG, abs=1e-6)
    assert r["scale"]["rel_error"] == pytest.approx(0.1)
    # one method's overall pools its frames; here one sequence, so the same numbers
    o = m["methods"]["shift"]["overall"]
    assert o["frames"] == n and o["missing"] == lost and o["recall"] == pytest.approx(s["recall"])
    assert json.loads(proc.stdout.strip().splitlines()[-1])["shift"]["missing"] == lost


def test_recovery_after_full_occlusion(evaluated, runs):
    _, m, _ = evaluated
    late = m["methods"]["late"]["sequences"]["000000"]
    assert late["occluded_frames"] == sum(b - a for a, b in runs)
    assert late["recover_frames"] == [0] * (len(runs) - 1) + [LATE]
    assert late["recall"] == pytest.approx(1 - LATE / late["frames"])


def test_tables_and_plots(evaluated):
    out, m, _ = evaluated
    md = out.joinpath("table_tracking.md").read_text().splitlines()
    rows = [r for r in md if r.startswith("| ")]
    assert rows[0].startswith("| Sequence | late Rec | late T.Err (m) |") and "shift ADD-S AUC" in rows[0]
    assert [r.split(" | ")[0] for r in rows[1:]] == ["| 000000", "| all (pooled)"]
    shift = [float(v) for v in rows[1].strip("| ").split(" | ")[11:16]]  # methods sorted: late, rot, shift
    adds_auc = m["methods"]["shift"]["sequences"]["000000"]["adds_auc"]
    assert shift == pytest.approx([40 / 44, SHIFT_M, 0.0, 0.895 * 40 / 44, adds_auc], abs=6e-4)
    csv = out.joinpath("table_tracking.csv").read_text().splitlines()
    assert csv[0].startswith("sequence,late/recall,") and len(csv) == 3
    rec = out.joinpath("table_recovery.md").read_text()
    assert "| 000000 |" in rec and "late recover (frames)" in rec and f", {LATE} |" in rec
    scale = out.joinpath("table_scale.md").read_text().splitlines()
    assert any(r.startswith("| rot | 000000 | 1.000 | 1.100 | 0.100 |") for r in scale)
    assert len([r for r in scale if r.startswith("| ")]) == 2  # header + the one run with scale.json
    for name in ("shift_000000", "rot_000000", "late_000000", "compare_000000"):
        png = out / "plots" / f"{name}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(out.rglob(".tmp-*"))


@pytest.mark.slow
def test_single_output_folder_and_one_method_layout(gen, pred, tmp_path):
    # pred = one tracker output, gt = one sequence folder (without the BOP copy): the method is named after
    # pred's parent
    shutil.copytree(gen / "sequences" / "000000", tmp_path / "seqs" / "000000")
    run_cli("eval", f"pred={pred / 'rot' / '000000'}", f"gt={tmp_path / 'seqs' / '000000'}",
            f"out={tmp_path / 'a'}", "plots=false")
    m = json.loads((tmp_path / "a" / "metrics.json").read_text())["methods"]
    assert list(m) == ["rot"] and m["rot"]["sequences"]["000000"]["r_err_deg"] == pytest.approx(ROT_DEG, abs=1e-6)
    assert not (tmp_path / "a" / "plots").exists() and not (tmp_path / "a" / "table_recovery.md").exists()
    # pred/SEQ/ob_in_cam (one method) against gen_data's root; a mesh passed explicitly
    mesh = next((gen / "sequences" / "000000" / "mesh").glob("*.obj"))
    run_cli("eval", f"pred={pred / 'shift'}", f"gt={gen}", f"out={tmp_path / 'b'}", f"mesh={mesh}", "units=m",
            "plots=false")
    m = json.loads((tmp_path / "b" / "metrics.json").read_text())["methods"]
    assert list(m) == ["shift"] and m["shift"]["overall"]["missing"] == len(DROPPED) + 1
    assert (tmp_path / "b" / "table_recovery.md").is_file()


def _fails(tmp_path, *args) -> str:
    stderr = refused("eval", *args, f"out={tmp_path / 'o'}", "plots=false")
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("eval: error: "), stderr
    return lines[0]


@pytest.mark.slow
def test_bad_inputs_give_one_line_errors(gen, pred, tmp_path):
    assert str(tmp_path / "nope") in _fails(tmp_path, f"pred={pred}", f"gt={tmp_path / 'nope'}")
    bad = tmp_path / "pred" / "000000"
    bad.mkdir(parents=True)  # a sequence folder without ob_in_cam/
    assert str(bad) in _fails(tmp_path, f"pred={tmp_path / 'pred'}", f"gt={gen}")
    other = tmp_path / "pred2" / "m" / "000007" / "ob_in_cam"
    other.mkdir(parents=True)  # a sequence that gt does not have
    assert "000007" in _fails(tmp_path, f"pred={tmp_path / 'pred2'}", f"gt={gen}")
    longer = tmp_path / "long" / "ob_in_cam"  # more frames than the sequence: another sequence's output
    shutil.copytree(pred / "rot" / "000000" / "ob_in_cam", longer)
    write_pose(longer / "000090.txt", np.eye(4))
    assert "000090.txt" in _fails(tmp_path, f"pred={longer.parent}", f"gt={gen / 'sequences' / '000000'}")


def test_library_helpers(tmp_path):
    vis = np.array([1, 0, 0, 0, 0, 0, 1, 1, 0, 0, 1] + [0] * 6)
    # the 2-frame gap is no full occlusion; the run that lasts to the end ends at len(vis) (no return)
    assert occlusion_runs(vis) == [(1, 6), (11, 17)]
    ok = np.array([1, 0, 0, 0, 0, 0, 0, 0, 1, 1], bool)
    assert frames_to_recover(ok, 6) == 2 and frames_to_recover(ok, 6, stop=8) is None
    out = TrackOutput(tmp_path)  # no track_log.csv, no scale.json
    assert out.read_states() is None and out.read_scale() is None
    (tmp_path / "scale.json").write_text('{"true_scale": 2}')
    with pytest.raises(LayoutError, match="scale.json"):
        out.read_scale()
    (tmp_path / "p" / "a" / "ob_in_cam").mkdir(parents=True)
    (tmp_path / "p" / "eval").mkdir()  # the evaluation's own output inside pred is skipped
    assert find_methods(tmp_path / "p", ["a"], exclude=[tmp_path / "p" / "eval"]) == {"p": {"a": tmp_path / "p" / "a"}}
