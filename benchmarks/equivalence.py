"""Bit-identical check of the annotation: the code at a git revision against the working tree.

    python benchmarks/equivalence.py                 # against HEAD (uncommitted changes)
    python benchmarks/equivalence.py --base main     # a branch against main
    python benchmarks/equivalence.py --long-minutes 5 --only lafan1_g1/walk1_subject1.csv

Both sides annotate the same clips (the real flat clips, the real terrain clips, the examples, and
optionally a long clip of walk1 played forwards and backwards), each in its own process with its
own tree first on the path; the revision is checked out with `git worktree` into a temporary
folder outside the repository, and its outputs are kept in the system's temporary folder keyed by
the revision's commit (never in the repository). Every field is compared exactly: floor, category,
every primitive field, the detected contacts, the support contacts, their cluster labels and the
validation figures. Each side uses the robot model its `terrainforge annotate` loads (the
collision-only G1 where the revision has it). Exit 1 on any difference.
"""

from __future__ import annotations

import argparse
import os
import pickle
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
SHARED = REPO.parent / "shared" / "data"      # --shared overrides it
# frame rates the real-data bench assumes for clips whose files do not say (terrainforge.bench.run)
ASSUMED_FPS = {"lafan1_g1": 30.0, "g1_moves": 60.0}
CONTACT_FIELDS = ("position", "normal", "link", "sample", "first_frame", "last_frame", "rest_position")
PRIMITIVE_FIELDS = ("center", "half_size", "quat", "category", "first_frame", "last_frame", "num_points",
                    "links")


def clip_list(long_minutes: float) -> list[tuple[str, Path, float | None]]:
    """(name, path, fps or None) of every clip compared."""
    out = []
    for folder in (SHARED / "motions", SHARED / "terrain_real"):
        for p in sorted(folder.rglob("*")):
            if p.suffix in (".csv", ".npz", ".pkl") and p.is_file():
                rel = p.relative_to(folder)
                out.append((f"{folder.name}/{rel}", p, ASSUMED_FPS.get(rel.parts[0])))
    out += [(f"examples/{p.name}", p, None) for p in sorted((REPO / "examples" / "motions").glob("*.npz"))]
    if long_minutes > 0:
        out.append((f"long_{long_minutes:g}min", Path(f"long:{long_minutes:g}"), None))
    return out


def contacts_dict(contacts) -> dict | None:
    if contacts is None:
        return None
    return {f: getattr(contacts, f) for f in CONTACT_FIELDS} | {"link_names": contacts.link_names}


def annotation_dict(annotation) -> dict:
    return {"floor_z": annotation.floor_z, "category": annotation.category,
            "primitives": [{f: getattr(p, f) for f in PRIMITIVE_FIELDS} for p in annotation.primitives],
            "contacts": contacts_dict(annotation.contacts), "supports": contacts_dict(annotation.supports),
            "object_contacts": contacts_dict(annotation.object_contacts), "labels": annotation.labels,
            "validation": vars(annotation.validation) if hasattr(annotation.validation, "__dict__")
            else annotation.validation}


def long_motion(minutes: float):
    from terrainforge.loaders import load_motion
    from terrainforge.motion import Motion
    walk = load_motion(SHARED / "motions" / "lafan1_g1" / "walk1_subject1.csv")
    need, pieces, forward = int(minutes * 60 * walk.fps), [], True
    while sum(len(p) for p in pieces) < need:
        pieces.append(walk.qpos if forward else walk.qpos[::-1])
        forward = not forward
    return Motion(qpos=np.concatenate(pieces)[:need], fps=walk.fps)


def dump(out: Path, names: list[str], long_minutes: float) -> None:
    """Annotate the clips with the terrainforge first on sys.path; one pickle per clip in `out`."""
    from terrainforge.loaders import load_motion
    from terrainforge.pipeline import annotate_motion
    from terrainforge.robot import load_robot
    try:                # the model annotation loads (older revisions load the full one)
        model = load_robot(collision_only=True)
    except TypeError:
        model = load_robot()
    for name, path, fps in clip_list(long_minutes):
        if name not in names:
            continue
        motion = long_motion(long_minutes) if str(path).startswith("long:") else load_motion(path, fps=fps)
        result = annotation_dict(annotate_motion(motion, model))
        with open(out / (name.replace("/", "__") + ".pkl"), "wb") as handle:
            pickle.dump(result, handle)
        print(f"  {name}: {result['category']}, {len(result['primitives'])} primitives", flush=True)


def run_side(tree: Path, out: Path, names: list[str], long_minutes: float) -> None:
    out.mkdir(parents=True, exist_ok=True)
    todo = [n for n in names if not (out / (n.replace("/", "__") + ".pkl")).exists()]
    if not todo:
        return
    env = {**os.environ, "PYTHONPATH": str(tree), "OMP_NUM_THREADS": "1"}
    subprocess.run([sys.executable, str(Path(__file__).resolve()), "--dump", str(out), "--shared", str(SHARED),
                    "--long-minutes", str(long_minutes), *todo], env=env, check=True, cwd=tree)


def differences(a, b, where: str) -> list[str]:
    """Where two dumped values differ (types, shapes, dtypes and every bit of the values)."""
    if isinstance(a, dict) and isinstance(b, dict):
        if a.keys() != b.keys():
            return [f"{where}: keys {sorted(a)} != {sorted(b)}"]
        return [d for k in a for d in differences(a[k], b[k], f"{where}.{k}")]
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)) and not isinstance(a, str):
        if len(a) != len(b):
            return [f"{where}: {len(a)} != {len(b)} items"]
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in differences(x, y, f"{where}[{i}]")]
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        if a.shape != b.shape or a.dtype != b.dtype:
            return [f"{where}: shape/dtype {a.shape} {a.dtype} != {b.shape} {b.dtype}"]
        same = np.array_equal(a, b, equal_nan=a.dtype.kind in "fc")
        return [] if same else [f"{where}: values differ ({int((a != b).sum())} entries)"]
    if isinstance(a, float) and isinstance(b, float) and np.isnan(a) and np.isnan(b):
        return []
    return [] if (type(a) is type(b) and a == b) else [f"{where}: {a!r} != {b!r}"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", help=argparse.SUPPRESS)
    parser.add_argument("--dump", help=argparse.SUPPRESS)
    parser.add_argument("--base", default="HEAD", help="git revision to compare against (default HEAD)")
    parser.add_argument("--long-minutes", type=float, default=0.0, help="add a long clip of this length")
    parser.add_argument("--only", nargs="*", help="compare only these clips (names as printed)")
    parser.add_argument("--shared", type=Path, default=SHARED, help="the shared data folder (default ../shared/data)")
    args = parser.parse_args()
    globals()["SHARED"] = args.shared.resolve()
    if args.dump:
        dump(Path(args.dump), args.names, args.long_minutes)
        return
    if not SHARED.is_dir():
        raise SystemExit(f"{SHARED}: the shared real clips are needed")
    names = [n for n, _, _ in clip_list(args.long_minutes)]
    if args.only:
        names = [n for n in names if any(n.endswith(o) for o in args.only)]
    commit = subprocess.run(["git", "rev-parse", args.base], cwd=REPO, capture_output=True, text=True,
                            check=True).stdout.strip()
    cache = Path(tempfile.gettempdir()) / "terrainforge-equivalence"
    reference = cache / commit
    with tempfile.TemporaryDirectory(dir=cache.parent) as tmp:
        todo = [n for n in names if not (reference / (n.replace("/", "__") + ".pkl")).exists()]
        if todo:
            tree = Path(tmp) / "base"
            subprocess.run(["git", "worktree", "add", "--detach", str(tree), commit], cwd=REPO,
                           check=True, capture_output=True)
            try:
                print(f"reference {commit[:10]}:", flush=True)
                run_side(tree, reference, todo, args.long_minutes)
            finally:
                subprocess.run(["git", "worktree", "remove", "--force", str(tree)], cwd=REPO, check=True)
        print("working tree:", flush=True)
        current = Path(tmp) / "current"
        run_side(REPO, current, names, args.long_minutes)
        failed = 0
        for n in names:
            file = n.replace("/", "__") + ".pkl"
            with open(reference / file, "rb") as h1, open(current / file, "rb") as h2:
                diff = differences(pickle.load(h1), pickle.load(h2), n)
            failed += bool(diff)
            print(f"{'DIFFERENT' if diff else 'identical'}  {n}")
            for d in diff[:10]:
                print(f"    {d}")
    print(f"\n{len(names) - failed} of {len(names)} clips bit-identical to {args.base} ({commit[:10]})")
    raise SystemExit(1 if failed else 0)


if __name__ == "__main__":
    main()
