"""The annotation of one clip: the stages in order, each a plain function of the previous result.

`annotate_motion` is the seam for corpus-scale runners: it takes one loaded clip and returns its
annotation; nothing in it touches files.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from terrainforge.dataset import ClipRecord, Primitive
from terrainforge.geometry import matrix_to_quat
from terrainforge.motion import Motion
from terrainforge.params import PipelineParams
from terrainforge.stages.categorize import categorize
from terrainforge.stages.cluster import cluster_contacts
from terrainforge.stages.contact import detect_contacts, plausible_supports
from terrainforge.stages.evidence import BoxFit, Contacts, Replay, RobotVolume
from terrainforge.stages.expand import expand_boxes
from terrainforge.stages.fit import fit_boxes, merge_overlapping, travel_path
from terrainforge.stages.floor import estimate_floor, split_floor
from terrainforge.stages.hands import bears_weight, drop_hanging, hands_at_tops, volume_without
from terrainforge.stages.objects import drop_object_contacts
from terrainforge.stages.penetration import filter_penetrating
from terrainforge.stages.replay import replay
from terrainforge.stages.seated import seated_supports
from terrainforge.stages.settle import settle_boxes
from terrainforge.stages.validate import Validation, validate_clip


@dataclass(frozen=True)
class Annotation:
    """Everything the pipeline found for one clip (the dataset row plus intermediate evidence)."""

    floor_z: float
    primitives: tuple[Primitive, ...]
    category: str
    contacts: Contacts          # detected contacts, less those on a moving object
    supports: Contacts          # terrain contacts that survived the filters
    labels: np.ndarray          # cluster label per support contact
    fits: tuple[BoxFit, ...]    # the boxes, aligned with `primitives`
    validation: Validation = Validation()   # physical checks of the result (terrainforge.stages.validate)
    object_contacts: Contacts | None = None  # contacts on the clip's moving object (terrainforge.stages.objects)

    @property
    def contact_frames(self) -> int:
        """Frames in which at least one surviving contact lies on a raised primitive."""
        frames: set[int] = set()
        for fit in self.fits:
            for k in fit.members:
                frames.update(range(self.supports.first_frame[k], self.supports.last_frame[k] + 1))
        return len(frames)


def to_primitive(fit: BoxFit, category: str, supports: Contacts) -> Primitive:
    m = fit.members
    links = tuple(sorted({supports.link_names[k] for k in supports.link[m]}))
    return Primitive(center=fit.center, half_size=fit.half_size, quat=matrix_to_quat(fit.rotation),
                     category=category, first_frame=int(supports.first_frame[m].min()),
                     last_frame=int(supports.last_frame[m].max()), num_points=int(len(m)), links=links)


def grow_and_settle(fits: list[BoxFit], volume: RobotVolume, supports: Contacts, floor_z: float,
                    travel, fps: float, params: PipelineParams) -> list[BoxFit]:
    """Expand, merge, regrow the merged and settle boxes against one robot volume."""
    if not fits:
        return []
    fits = expand_boxes(fits, volume, supports, floor_z, params.expand)
    fits, merged = merge_overlapping(fits, supports, floor_z, params.fit, travel=travel)
    if any(merged):
        regrown = expand_boxes([f for f, m in zip(fits, merged) if m], volume, supports, floor_z,
                               params.expand)
        fits = [f for f, m in zip(fits, merged) if not m] + regrown
    return settle_boxes(fits, volume, supports, params.settle, fps)


def annotate_replay(rep: Replay, params: PipelineParams = PipelineParams(),
                    object_pose: np.ndarray | None = None) -> Annotation:
    contacts, on_object = drop_object_contacts(detect_contacts(rep, params.contact), rep, object_pose,
                                               params.objects)
    floor_z = estimate_floor(contacts, rep, params.floor)
    _, candidates = split_floor(contacts, floor_z, params.floor)
    candidates, _ = seated_supports(candidates, rep, floor_z, params.floor.band, params.seated)
    candidates = drop_hanging(candidates, rep, params.hands)
    candidates = plausible_supports(candidates, params.contact)
    supports = filter_penetrating(candidates, rep, floor_z, params.penetration)
    labels = cluster_contacts(supports, params.cluster)
    travel = travel_path(rep.root_pos[:, :2], rep.fps, params.fit)
    fits = fit_boxes(supports, labels, floor_z, params.fit, travel)
    # the later stages read only the capsule segments: dropping the proxies' poses here frees a
    # long clip's largest arrays before the robot volume and the box growth take their memory
    # (when the caller keeps no reference to the replay, as annotate_motion)
    rep = rep.segments_only()
    if fits:
        whole = RobotVolume.from_replay(rep, supports.link_names)
        # hands resting on a top the body is on are no obstacle to it; a box only hands touched
        # meets the whole robot (terrainforge.hands)
        body = volume_without(whole, hands_at_tops(rep, supports, params.hands))
        weighted = [bears_weight(f.members, supports, params.hands) for f in fits]
        fits = grow_and_settle([f for f, w in zip(fits, weighted) if w],
                               body, supports, floor_z, travel, rep.fps, params) + \
            grow_and_settle([f for f, w in zip(fits, weighted) if not w],
                            whole, supports, floor_z, travel, rep.fps, params)
    cats, clip_category = categorize(fits, supports, floor_z, params.categorize)
    primitives = tuple(to_primitive(f, c, supports) for f, c in zip(fits, cats))
    return Annotation(floor_z=floor_z, primitives=primitives, category=clip_category,
                      contacts=contacts, supports=supports, labels=labels, fits=tuple(fits),
                      validation=validate_clip(rep, primitives, floor_z, contacts),
                      object_contacts=on_object)


def annotate_motion(motion: Motion, model: mujoco.MjModel,
                    params: PipelineParams = PipelineParams()) -> Annotation:
    return annotate_replay(replay(motion, model, params.replay), params, motion.object_pose)


def to_record(annotation: Annotation, motion: Motion, clip_id: str, source: str) -> ClipRecord:
    return ClipRecord(clip_id=clip_id, source=source, qpos=motion.qpos, floor_z=annotation.floor_z,
                      category=annotation.category, primitives=annotation.primitives, fps=motion.fps,
                      contact_seconds=annotation.contact_frames / motion.fps,
                      num_contact_points=len(annotation.supports),
                      penetration_max=annotation.validation.penetration_max,
                      penetration_rate=annotation.validation.penetration_rate,
                      contacts_on_support=annotation.validation.contacts_on_support,
                      source_fps=float("nan") if motion.source_fps is None else float(motion.source_fps),
                      source_fps_assumed=bool(motion.fps_assumed))
