"""Link groups of the G1's contact links (suffixes of `replay.CONTACT_LINKS` names), defined once.

Stages take these as parameter defaults and test a link name with `name.endswith(group)`."""

from __future__ import annotations

from terrainforge.paramspec import param

FEET = ("foot",)
PELVIS = ("pelvis", "hip")                     # sits on a seat's top, never reaches past its edge
THIGHS = ("thigh",)                            # slope down past a seat's front edge
SEAT_LINKS = PELVIS + THIGHS                   # what a body sits on
HANDS = ("hand", "forearm")                     # what reaches for tables, walls and carried things
TORSO = ("torso",)                              # lies on a bench, leans on a backrest
LEGS_AND_BODY = ("foot", "shin") + SEAT_LINKS   # rest on supports from above only
SUPPORT_LINKS = ("foot", "shin") + SEAT_LINKS + TORSO   # bear the body's weight


# the contact links (`replay.CONTACT_LINKS` maps the G1's bodies onto these) and what a group may
# name: a whole link name or the part after its side prefix
SIDED_PARTS = ("hip", "thigh", "shin", "foot", "forearm", "hand")
CONTACT_LINK_NAMES = ("pelvis", "torso") + tuple(side + part for part in SIDED_PARTS for side in ("left_", "right_"))
GROUP_ITEMS = CONTACT_LINK_NAMES + SIDED_PARTS


def links_param(default: tuple[str, ...], doc: str):
    """A stage parameter naming link groups: each item a contact link name or a part after its side
    prefix (a typo in a config is refused on loading, not silently matched by no link)."""
    return param(default, doc, choices=GROUP_ITEMS)


def in_group(name: str, group: tuple[str, ...]) -> bool:
    """Whether a link name (e.g. "left_hip") belongs to a group of suffixes."""
    return name.endswith(tuple(group))
