"""Link groups of the G1's contact links (suffixes of `replay.CONTACT_LINKS` names), defined once.

Stages take these as parameter defaults and test a link name with `name.endswith(group)`."""

from __future__ import annotations

FEET = ("foot",)
PELVIS = ("pelvis", "hip")                     # sits on a seat's top, never reaches past its edge
THIGHS = ("thigh",)                            # slope down past a seat's front edge
SEAT_LINKS = PELVIS + THIGHS                   # what a body sits on
HANDS = ("hand", "forearm")                     # what reaches for tables, walls and carried things
TORSO = ("torso",)                              # lies on a bench, leans on a backrest
LEGS_AND_BODY = ("foot", "shin") + SEAT_LINKS   # rest on supports from above only
SUPPORT_LINKS = ("foot", "shin") + SEAT_LINKS + TORSO   # bear the body's weight


def in_group(name: str, group: tuple[str, ...]) -> bool:
    """Whether a link name (e.g. "left_hip") belongs to a group of suffixes."""
    return name.endswith(tuple(group))
