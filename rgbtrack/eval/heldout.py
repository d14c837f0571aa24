"""The held-out protocol: which seed pool a bundle was trained on, which one evaluation data comes from, the
three standard evaluation sets, and the three-column tables every results script prints.

A gen_data folder's *seed pool* is its ``seed``: the distractor meshes come from the seed alone and each
scene's draws from (seed, mode, scene id), so two folders of one seed share the distractor pool (and, in one
mode, their scenes) whatever their renderer or mode. Hence:

- **same pool**: the evaluation data shares a seed with the training data (or is its very folder), whatever
  the renderer: it shows how much the networks fit their own training scenes;
- **new pool**: another seed, rendered by a backend the training used (its data's or its crops');
- **other renderer**: another seed, rendered by a backend neither the training data nor the networks' crops
  used (pyrender with MSAA and shadows, ``renderer=pyrender_hq``, against MuJoCo);
- **unknown**: either side's seed is not known (an external BOP dataset, a bundle that records no seed).

``EVAL_SETS`` defines the three sets once (seed offsets from the training seed, renderer); ``make_eval_set``
makes or reuses one with gen_data and checks its relation. ``python -m rgbtrack.eval.heldout`` exposes
both for shell scripts (``scripts/demo.sh``)::

    python -m rgbtrack.eval.heldout make bundle=A.pt[,B.pt] root=DIR [sets=new_pool,other_renderer]
        [mode=sequence] [n=1] [other_renderer=pyrender_hq] [gen_data overrides, e.g. object_set=box]
    python -m rgbtrack.eval.heldout table new_pool=EVALDIR other_renderer=EVALDIR [metric=adds_auc]
"""

from __future__ import annotations

import json
import logging
import subprocess
import sys
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

from omegaconf import OmegaConf

from rgbtrack.config import CONF_DIR
from rgbtrack.data.layouts import EVAL_PATHS, GEN_PATHS, read_gen_manifest
from rgbtrack.errors import RgbtrackError
from rgbtrack.models.bundle import ModelEntry, load_bundle

log = logging.getLogger("rgbtrack.eval.heldout")

SAME, NEW, OTHER, UNKNOWN = "same pool", "new pool", "other renderer", "unknown"
RELATIONS = (SAME, NEW, OTHER, UNKNOWN)


class HeldOutError(RgbtrackError):
    """Evaluation data is not what its column claims (e.g. a "new pool" set drawn from the training seed)."""


@dataclass(frozen=True)
class Pool:
    """Where data comes from, as far as the held-out protocol cares.

    Attributes:
        seeds: gen_data seeds (one for a data folder; a bundle joined from runs on two folders may have
            two); empty when unknown.
        renderers: backends that rendered the observations (the manifest's ``renderer``).
        crop_renderers: backends the networks' crops were rendered with (training pools only).
        data: resolved data folders (a training pool: the folders it trained on).
        mode: gen_data's mode (train / sequence), None when unknown or mixed.
        source: where this was read from, for messages.
        manifest: the gen_data manifest (a single-folder pool), for making look-alike sets.
    """

    seeds: frozenset[int] = frozenset()
    renderers: frozenset[str] = frozenset()
    crop_renderers: frozenset[str] = frozenset()
    data: frozenset[str] = frozenset()
    mode: str | None = None
    source: str = ""
    manifest: dict | None = field(default=None, compare=False, repr=False)

    @property
    def seed(self) -> int | None:
        """The seed when there is exactly one."""
        return next(iter(self.seeds)) if len(self.seeds) == 1 else None

    @property
    def all_renderers(self) -> frozenset[str]:
        return self.renderers | self.crop_renderers

    def union(self, other: Pool) -> Pool:
        same = self.manifest if self.manifest == other.manifest else None
        return Pool(self.seeds | other.seeds, self.renderers | other.renderers,
                    self.crop_renderers | other.crop_renderers, self.data | other.data,
                    self.mode if self.mode == other.mode else None,
                    self.source if self.source == other.source else f"{self.source}; {other.source}", same)

    def describe(self) -> str:
        seeds = ",".join(str(s) for s in sorted(self.seeds)) or "unknown"
        rend = ",".join(sorted(self.all_renderers)) or "unknown"
        return f"seed {seeds}, renderer {rend}"

    def to_json(self) -> dict:
        return {"seeds": sorted(self.seeds), "renderers": sorted(self.renderers),
                "crop_renderers": sorted(self.crop_renderers), "mode": self.mode, "source": self.source}


def _resolved(path) -> frozenset[str]:
    return frozenset({str(Path(path).resolve())}) if path else frozenset()


def _manifest_pool(m: dict, source: str, data=None, crop: frozenset[str] = frozenset()) -> Pool:
    return Pool(frozenset({int(m["seed"])}), frozenset({str(m["renderer"])}), crop, _resolved(data),
                str(m.get("mode")) if m.get("mode") else None, source, m)


def data_pool(data_dir: str | Path) -> Pool | None:
    """The seed pool of a gen_data folder (seed, renderer backend, mode from its manifest); None without one."""
    m = read_gen_manifest(data_dir)
    if m is None:
        return None
    return _manifest_pool(m, str(Path(data_dir) / GEN_PATHS["manifest"]), data_dir)


def _crop_backend(cfg: dict) -> frozenset[str]:
    r = cfg.get("renderer")
    if isinstance(r, Mapping):
        r = r.get("backend")
    return frozenset({str(r)}) if r else frozenset()


def entry_pool(entry: ModelEntry) -> Pool:
    """The seed pool one network was trained on.

    Bundles record their data's manifest (``provenance["data_manifest"]``, None for a folder gen_data did not
    make). Older bundles (the shipped one) lack it: the recorded data folder's manifest if the folder still
    exists, else the training config's ``seed`` (an assumption, warned about: it seeds the training, not
    gen_data; the shipped bundle's data, data/box_recipe, was gen_data seed 0 and its config's seed is 0),
    else unknown (warned about).
    """
    prov = entry.provenance or {}
    cfg = prov.get("config") or {}
    crop = _crop_backend(cfg)
    data = prov.get("data") or cfg.get("data")
    where = f"the {entry.kind}'s"
    if "data_manifest" in prov:
        if prov["data_manifest"] is None:
            log.warning("%s training data %s was not made by gen_data: its seed pool is unknown", where, data)
            return Pool(crop_renderers=crop, data=_resolved(data), source=f"{where} data has no gen_data manifest")
        return _manifest_pool(prov["data_manifest"], f"{where} recorded data_manifest", data, crop)
    for d in dict.fromkeys(p for p in (prov.get("data"), cfg.get("data")) if p):
        m = read_gen_manifest(d) if Path(d).is_dir() else None
        if m is not None:
            return _manifest_pool(m, f"{d}/{GEN_PATHS['manifest']} ({where} recorded data folder)", d, crop)
    if cfg.get("seed") is not None:
        seed = int(cfg["seed"])
        log.warning("%s bundle entry records no gen_data seed and its data folder %s is gone: assuming the "
                    "training config's seed %d", where, data, seed)
        return Pool(frozenset({seed}), crop_renderers=crop, data=_resolved(data),
                    source=f"{where} training config seed {seed} (assumed)")
    log.warning("%s training data's seed pool is unknown", where)
    return Pool(crop_renderers=crop, data=_resolved(data), source=f"{where} provenance (unknown)")


BundleLike = str | Path | Mapping[str, ModelEntry] | Pool


def training_pool(bundle: BundleLike | Iterable[BundleLike]) -> Pool:
    """The seed pool a bundle (a file, a run folder, loaded entries; or several of these) was trained on: the
    union over its networks. Its ``seeds`` are empty when unknown."""
    if isinstance(bundle, Pool):
        return bundle
    if isinstance(bundle, Mapping):
        pools = [entry_pool(e) for e in bundle.values()]
    elif isinstance(bundle, (str, Path)):
        pools = [entry_pool(e) for e in load_bundle(bundle).values()]
    else:
        pools = [training_pool(b) for b in bundle]
    if not pools:
        raise HeldOutError("no bundle entries to read a training pool from")
    out = pools[0]
    for p in pools[1:]:
        out = out.union(p)
    return out


def relation(train: Pool | None, data: Pool | None) -> str:
    """How evaluation data (``data``) relates to the training pool: SAME, NEW, OTHER or UNKNOWN.

    Same seed (or the very folder) -> same pool, whatever the renderer; another seed rendered by a backend
    the training used (for its data or its crops) -> new pool; by none of them -> other renderer."""
    if train is None or data is None:
        return UNKNOWN
    if train.data & data.data or train.seeds & data.seeds:
        return SAME
    if not train.seeds or not data.seeds or not data.renderers:
        return UNKNOWN
    return OTHER if not (data.renderers & train.all_renderers) else NEW


def check_held_out(bundle: BundleLike, data_dir: str | Path, expect: str) -> str:
    """The relation of ``data_dir`` to the bundle's training pool; HeldOutError when it is not ``expect`` (a
    relation or an EVAL_SETS key), a warning when it is unknown."""
    expect = EVAL_SETS[expect].label if expect in EVAL_SETS else expect
    if expect not in RELATIONS:
        raise HeldOutError(f"unknown held-out relation {expect!r} (use {', '.join(RELATIONS)})")
    train = training_pool(bundle)
    data = data_pool(data_dir) or Pool(data=_resolved(data_dir), source=f"{data_dir} (no gen_data manifest)")
    rel = relation(train, data)
    if rel == expect:
        return rel
    if rel == UNKNOWN:
        log.warning("%s: cannot tell whether it is a %s of the training data (%s; %s): its column is %r",
                    data_dir, expect, train.describe(), data.describe(), UNKNOWN)
        return rel
    raise HeldOutError(f"{data_dir} ({data.describe()}) is the {rel} of the bundle's training data "
                       f"({train.describe()}, from {train.source}), not the {expect} its results would claim")


# ---- the three standard evaluation sets ---------------------------------------------------------------------


@dataclass(frozen=True)
class EvalSet:
    """One column of every results table.

    Attributes:
        label: the column's name, and the relation its data must have to the training pool.
        seed_offset: gen_data's seed is the training pool's (largest) seed plus this.
        renderer: gen_data's ``renderer=`` group; None: the backend of the training data (else its crops).
    """

    label: str
    seed_offset: int
    renderer: str | None


# The other renderer draws the new pool's very scenes (same seed, same states): the gap between the two
# columns is the renderer's alone, not that of other motions and backdrops (an earlier seed 2000 set
# measured 0.22 AUC *above* its new pool, from easier sequences).
EVAL_SETS = {
    "same_pool": EvalSet(SAME, 0, None),
    "new_pool": EvalSet(NEW, 1000, None),
    "other_renderer": EvalSet(OTHER, 1000, "pyrender_hq"),
}


@dataclass(frozen=True)
class EvalData:
    """An evaluation set made (or found) by ``make_eval_set``."""

    key: str
    path: Path
    seed: int
    renderer: str
    relation: str

    @property
    def header(self) -> str:
        """Its table column: e.g. "new pool (seed 1000, mujoco)"."""
        label = EVAL_SETS[self.key].label
        note = "" if self.relation == label else f"; relation {self.relation}"
        return f"{label} (seed {self.seed}, {self.renderer}{note})"

    def to_json(self) -> dict:
        return {"path": str(self.path), "seed": self.seed, "renderer": self.renderer, "relation": self.relation}


def set_seed(train: Pool, key: str) -> int:
    """gen_data's seed of the set ``key`` for this training pool (the largest training seed + the offset)."""
    if not train.seeds:
        log.warning("the training seed is unknown: the %s set takes seed %d (its relation is unknown)", key,
                    EVAL_SETS[key].seed_offset)
    return max(train.seeds, default=0) + EVAL_SETS[key].seed_offset


def set_renderer(train: Pool, key: str, override: str | None = None) -> str:
    """gen_data's ``renderer=`` group of the set ``key``: ``override``, the set's own, else the training's."""
    r = override or EVAL_SETS[key].renderer
    if r is None:
        backends = sorted(train.renderers or train.crop_renderers)
        r = backends[0] if backends else "mujoco"
    return r


def renderer_backend(group: str) -> str:
    """The backend of gen_data's ``renderer=group`` (e.g. pyrender_hq -> pyrender)."""
    path = CONF_DIR / "renderer" / f"{group}.yaml"
    if not path.is_file():
        have = ", ".join(sorted(p.stem for p in path.parent.glob("*.yaml")))
        raise HeldOutError(f"renderer={group}: no such renderer config (have: {have})")
    return str(OmegaConf.load(path).backend)


def _scene_group(name: str) -> dict:
    """The values of the ``scene=name`` config group (its defaults list resolved)."""
    node = OmegaConf.load(CONF_DIR / "scene" / f"{name}.yaml")
    merged = OmegaConf.create()
    for d in node.pop("defaults", []) or []:
        if d != "_self_":
            merged = OmegaConf.merge(merged, OmegaConf.create(_scene_group(str(d))))
    return json.loads(json.dumps(OmegaConf.to_container(OmegaConf.merge(merged, node))))


def _override(v) -> str:
    return json.dumps(v, separators=(",", ":"))


def scene_overrides(scene: Mapping) -> list[str]:
    """gen_data overrides that reproduce a manifest's ``scene`` settings: the nearest ``scene=`` group and the
    values that differ from it."""
    scene = json.loads(json.dumps(dict(scene)))
    best = None
    for g in sorted(p.stem for p in (CONF_DIR / "scene").glob("*.yaml")):
        vals = _scene_group(g)
        diff = [(f"scene.{k}" if k in vals else f"++scene.{k}") + f"={_override(v)}"
                for k, v in sorted(scene.items()) if vals.get(k) != v]
        if best is None or len(diff) < len(best[1]):
            best = (g, diff)
    return [f"scene={best[0]}", *best[1]]


def gen_args_like(manifest: Mapping) -> list[str]:
    """gen_data overrides for data like a manifest's (objects, units, image format, backgrounds, scene): all
    but its seed, renderer and mode."""
    args = [f"objects={_override(list(manifest['objects']))}", f"units={manifest['units']}"]
    if manifest.get("rgb_ext"):
        args.append(f"rgb_ext={manifest['rgb_ext']}")
    if manifest.get("backgrounds"):
        args.append(f"backgrounds={manifest['backgrounds']}")
    return args + scene_overrides(manifest.get("scene") or {})


def make_eval_set(key: str, train: BundleLike, root: str | Path, *, mode: str, n: int,
                  gen_args: Iterable[str] = (), renderer: str | None = None,
                  python: str = sys.executable) -> EvalData:
    """Make (or reuse: gen_data resumes a folder and refuses one made with other settings) the set ``key`` of
    EVAL_SETS under ``root`` (``root/KEY_seedS_RENDERER``) with ``python -m rgbtrack.gen_data``, and check it
    is what its column claims (``check_held_out``).

    Args:
        mode: gen_data's mode (sequence for tracking, train for the training results); n: its ``n``.
        gen_args: more gen_data overrides (objects / object_set, scene, ...; e.g. ``gen_args_like``).
        renderer: the renderer group instead of the set's own (e.g. pyrender while pyrender_hq is missing).
    """
    if key not in EVAL_SETS:
        raise HeldOutError(f"unknown evaluation set {key!r} (use {', '.join(EVAL_SETS)})")
    pool = training_pool(train)
    seed, rend = set_seed(pool, key), set_renderer(pool, key, renderer)
    out = Path(root) / f"{key}_seed{seed}_{rend}"
    # refused before generating when the set's seed and backend already say it is not what it claims
    planned = relation(pool, Pool(frozenset({seed}), frozenset({renderer_backend(rend)})))
    if planned not in (EVAL_SETS[key].label, UNKNOWN):
        raise HeldOutError(f"the {key} set (seed {seed}, renderer={rend}) would be the {planned} of the bundle's "
                           f"training data ({pool.describe()}), not the {EVAL_SETS[key].label}")
    cmd = [python, "-m", "rgbtrack.gen_data", f"n={n}", f"mode={mode}", f"seed={seed}", f"renderer={rend}",
           f"out={out}", "progress=false", *gen_args]
    log.info("%s set: %s", key, " ".join(cmd[1:]))
    # gen_data's summary goes to stderr: a caller's stdout holds its own results
    proc = subprocess.run(cmd, stdout=sys.stderr, check=False)
    if proc.returncode != 0:
        raise HeldOutError(f"gen_data failed making the {key} set in {out} (exit {proc.returncode}; its error is "
                           f"above)")
    return EvalData(key, out, seed, rend, check_held_out(pool, out, key))


def make_sequence_sets(sets: str, bundle: BundleLike, root: str | Path, *, n: int, other_renderer: str = "",
                       scene: str = "", object_set: str = "box") -> tuple[Pool, list[EvalData]]:
    """The held-out tracking sequences a results script reports: ``bundle``'s training pool, and each set of
    ``sets`` (comma-separated EVAL_SETS keys; the same pool only beside another) made or found under ``root``,
    ``n`` sequences of ``object_set`` (``scene`` a gen_data scene group; ``other_renderer`` replaces the
    other-renderer set's renderer group)."""
    keys = [k for k in sets.split(",") if k]
    if not set(keys) - {"same_pool"}:
        raise HeldOutError("sets: the same pool is shown only beside new_pool and/or other_renderer")
    pool = training_pool(bundle)
    gen_args = [f"object_set={object_set}", *([f"scene={scene}"] if scene else [])]
    return pool, [make_eval_set(k, pool, root, mode="sequence", n=n, gen_args=gen_args,
                                renderer=(other_renderer or None) if k == "other_renderer" else None) for k in keys]


# ---- tables ---------------------------------------------------------------------------------------------------


def three_column_table(rows: Mapping[str, Mapping[str, float | None]], metric: str,
                       headers: Mapping[str, str] | None = None, digits: int = 3) -> str:
    """A Markdown table: one row per ``rows`` key (method / mode), one column per EVAL_SETS key present in any
    row (same pool | new pool | other renderer, in that order); ``metric`` heads the first column, ``headers``
    may name the others (``EvalData.header``). A missing value is "-"."""
    cols = [k for k in EVAL_SETS if any(k in r for r in rows.values())]
    unknown = sorted({k for r in rows.values() for k in r} - set(EVAL_SETS))
    if unknown:
        raise HeldOutError(f"table columns must be EVAL_SETS keys ({', '.join(EVAL_SETS)}), got {unknown}")
    headers = headers or {}
    head = [metric, *(headers.get(k, EVAL_SETS[k].label) for k in cols)]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    for name, r in rows.items():
        cells = [("-" if r.get(k) is None else f"{r[k]:.{digits}f}") for k in cols]
        lines.append("| " + " | ".join([name, *cells]) + " |")
    return "\n".join(lines) + "\n"


def eval_table(evals: Mapping[str, str | Path], metric: str = "adds_auc",
               headers: Mapping[str, str] | None = None, label: str | None = None) -> str:
    """The three-column table of ``rgbtrack.eval`` runs, one per set (``{set key: its out folder}``): one row
    per method, ``metric`` of its pooled frames (metrics.json ``overall``; ``label`` names it, default the
    key). Columns are headed by ``headers``, else by the seed and backend of each run's ground truth (its
    gen_data manifest)."""
    rows: dict[str, dict[str, float]] = {}
    headers = dict(headers or {})
    for key, folder in evals.items():
        doc = json.loads((Path(folder) / EVAL_PATHS["metrics"]).read_text())
        for method, res in doc["methods"].items():
            rows.setdefault(method, {})[key] = res["overall"].get(metric)
        pool = data_pool(doc.get("settings", {}).get("gt") or "")
        if key not in headers and pool is not None and pool.seed is not None:
            headers[key] = f"{EVAL_SETS[key].label} (seed {pool.seed}, {','.join(sorted(pool.renderers))})"
    return three_column_table(rows, label or metric, headers)


# ---- python -m rgbtrack.eval.heldout -------------------------------------------------------------------------


def main(argv: list[str]) -> None:
    if not argv or argv[0] not in ("make", "table"):
        raise HeldOutError("usage: python -m rgbtrack.eval.heldout make bundle=A[,B] root=DIR [sets=...] "
                           "[mode=sequence] [n=1] [other_renderer=G] [gen_data overrides] | table SET=EVALDIR ... "
                           "[metric=adds_auc]")
    keys = {"make": {"bundle": None, "root": None, "sets": "new_pool,other_renderer", "mode": "sequence", "n": "1",
                     "other_renderer": ""},
            "table": {"metric": "adds_auc", **{k: "" for k in EVAL_SETS}}}[argv[0]]
    args, rest = dict(keys), []
    for a in argv[1:]:
        k, _, v = a.partition("=")
        if k in args:
            args[k] = v
        else:
            rest.append(a)
    if argv[0] == "table":
        if rest:
            raise HeldOutError(f"table: unknown arguments {rest}")
        label = {"adds_auc": "ADD-S AUC", "add_auc": "ADD AUC"}.get(args["metric"], args["metric"])
        print(eval_table({k: args[k] for k in EVAL_SETS if args[k]}, args["metric"], label=label), end="")
        return
    missing = [k for k in ("bundle", "root") if not args[k]]
    if missing:
        raise HeldOutError(f"make: give {' and '.join(f'{k}=' for k in missing)}")
    pool = training_pool(args["bundle"].split(","))
    made = [make_eval_set(k, pool, args["root"], mode=args["mode"], n=int(args["n"]), gen_args=rest,
                          renderer=(args["other_renderer"] or None) if k == "other_renderer" else None)
            for k in args["sets"].split(",")]
    print(" ".join(str(d.path) for d in made))


if __name__ == "__main__":
    from rgbtrack.errors import main_guard

    logging.basicConfig(level=logging.WARNING, format="%(name)s: %(message)s", stream=sys.stderr)
    with main_guard("heldout"):
        main(sys.argv[1:])
