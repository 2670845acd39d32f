"""The modes of the constraint units and the reasons a solution contradicts one, as enums with the names and
order of the compiled core's (src/core/constraints.hpp: enum Mode, enum class Violation). Both are strings
too (``Mode.STICKING == "sticking"``), so reports print and compare as their values."""

from __future__ import annotations

from enum import Enum


class _Named(str, Enum):
    def __str__(self) -> str:
        return self.value

    def __format__(self, spec: str) -> str:
        return format(self.value, spec)


class Mode(_Named):
    """A unit's mode: a contact point separated, sticking or sliding; a joint's dry friction stuck or slipping;
    a joint limit's row inactive or active."""

    SEPARATED = "separated"
    STICKING = "sticking"
    SLIDING = "sliding"
    STUCK = "stuck"
    SLIPPING = "slipping"
    INACTIVE = "inactive"
    ACTIVE = "active"


class Violation(_Named):
    """Why a solution (impulses lambda, constraint velocities c) contradicts a unit's mode; the value is the
    message a fallback step reports."""

    APPROACHING = "separated contact approaching the ground"
    NEGATIVE_NORMAL = "negative normal impulse"
    OUTSIDE_CONE = "sticking impulse outside the friction cone"
    CONTACT_NOT_OPPOSED = "sliding contact not slipping against its friction"
    BEYOND_FRICTION = "stuck impulse beyond the friction level"
    JOINT_NOT_OPPOSED = "slipping joint not slipping against its friction"
    NEGATIVE_LIMIT = "negative limit impulse"
    CROSSED = "inactive limit being crossed"
