"""Audit sampling: stratification, seeds, small categories, the dataset hash that ties verdicts to it."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from terrainforge.audit import run
from terrainforge.audit.sampling import (AuditError, SampleParams, category_shares, dataset_hash, draw_sample,
                                         load_sample)
from terrainforge.dataset import ClipRecord, Primitive, write_dataset


def corpus(counts: dict[str, int], frames: int = 4) -> list[ClipRecord]:
    """Clips of the given categories (a standing root, one box each unless `none`)."""
    records = []
    for category, n in counts.items():
        for k in range(n):
            qpos = np.zeros((frames, 36), np.float32)
            qpos[:, 2], qpos[:, 3] = 0.79, 1.0
            box = Primitive(center=np.array([0.5, 0, 0.1]), half_size=np.array([0.2, 0.2, 0.1]),
                            quat=np.array([1.0, 0, 0, 0]), category=category, last_frame=frames - 1,
                            links=("left_foot",))
            records.append(ClipRecord(clip_id=f"{category}_{k:03d}-{k:010x}", source=f"{category}/{k}.csv",
                                      qpos=qpos, floor_z=0.0, category=category,
                                      primitives=() if category == "none" else (box,),
                                      penetration_max=0.004, contacts_on_support=0.9))
    return records


UNEVEN = {"stairs": 80, "chair": 60, "box": 10, "other": 55, "none": 30}


def test_sample_is_split_evenly_and_small_categories_give_all_they_have():
    sample = draw_sample(corpus(UNEVEN), SampleParams(size=200, seed=0), "d.parquet", "0" * 64)
    assert sample.drawn == {"stairs": 50, "chair": 50, "box": 10, "other": 50}
    assert len({c.clip_id for c in sample.clips}) == 160
    assert all(c.category != "none" for c in sample.clips)
    assert [c.index for c in sample.clips] == list(range(160))
    assert sample.shortfalls() == ["box: 10 clips in the dataset, fewer than its share of 50; all 10 drawn"]
    # one presentation order mixing the strata: no category fills the first 40 clips
    assert len(Counter(c.category for c in sample.clips[:40])) == 4


def test_shares_and_requested_strata():
    assert category_shares(10, ("stairs", "chair", "box", "other")) == {"stairs": 3, "chair": 3, "box": 2, "other": 2}
    sample = draw_sample(corpus(UNEVEN), SampleParams(size=10, seed=3, categories=("stairs", "none")), "d", "0" * 64)
    assert sample.drawn == {"stairs": 5, "none": 5}
    with pytest.raises(AuditError, match="--sample 0"):
        SampleParams(size=0)
    with pytest.raises(AuditError, match="unknown"):
        SampleParams(categories=("stairs", "ramp"))


def test_same_seed_same_sample_whatever_the_row_order_other_seed_another():
    records = corpus(UNEVEN)
    params = SampleParams(size=40, seed=7)
    a = draw_sample(records, params, "d", "0" * 64)
    b = draw_sample(list(reversed(records)), params, "d", "0" * 64)
    assert [c.clip_id for c in a.clips] == [c.clip_id for c in b.clips]
    c = draw_sample(records, SampleParams(size=40, seed=8), "d", "0" * 64)
    assert {x.clip_id for x in a.clips} != {x.clip_id for x in c.clips}
    # a category's draw does not depend on which other categories are present
    only_stairs = draw_sample(records, SampleParams(size=10, seed=7, categories=("stairs",)), "d", "0" * 64)
    assert sorted(x.clip_id for x in a.clips if x.category == "stairs") == \
        sorted(x.clip_id for x in only_stairs.clips)

def test_audit_folder_is_tied_to_the_dataset_and_a_changed_one_is_refused(tmp_path, capsys):
    data = tmp_path / "data.parquet"
    write_dataset(corpus({"stairs": 6, "box": 3}), data, {}, "robot")
    folder = tmp_path / "audit"
    drawn = run.open_or_draw(folder, str(data), 8, None, ("stairs", "box"), run.Console(quiet=True))
    sample = load_sample(folder)
    assert sample.dataset_sha256 == dataset_hash(data)
    assert sample.drawn == {"stairs": 4, "box": 3}
    # same dataset: resumed, same sample; another --seed on it is refused
    assert drawn.clips == sample.clips
    assert run.open_or_draw(folder, str(data), None, None, None, run.Console(quiet=True)).clips == sample.clips
    with pytest.raises(AuditError, match="drawn with --seed 0, not 5"):
        run.open_or_draw(folder, str(data), None, 5, None, run.Console(quiet=True))
    # one clip more: other bytes, refused in one line by the command
    write_dataset(corpus({"stairs": 7, "box": 3}), data, {}, "robot")
    capsys.readouterr()
    assert run.start(str(data), None, None, str(folder), serve=False, quiet=True) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert "changed since" in err and "data.parquet" in err
