"""The interface's constants, taken from the generated messages: dsdm_msgs/msg/*.msg is their
one home (Command.MODE_*, State.PHASE_*, State.FAULT_*, State.REACTION_*). Importing the
generated message classes does not import rclpy, so the pure modules use them from here (as
plain ints: a message class attribute costs a property call on the 1 kHz path).
"""
from __future__ import annotations

from dsdm_msgs.msg import Command, State


def names(cls, prefix: str) -> dict[int, str]:
    """{value: NAME} of the constants PREFIX_NAME of a generated message class."""
    return {getattr(cls, k): k[len(prefix):] for k in dir(cls)
            if k.startswith(prefix) and k.isupper()}


def _take(cls, prefix: str, wanted: str) -> tuple:
    """The values of PREFIX_NAME for each NAME of `wanted` (an AttributeError names the one the
    message lacks)."""
    return tuple(getattr(cls, prefix + n) for n in wanted.split())


MODE_HIGH_SPEED, MODE_HIGH_FORCE = _take(Command, 'MODE_', 'HIGH_SPEED HIGH_FORCE')
MODE_NAMES = names(Command, 'MODE_')

(PHASE_DISABLED, PHASE_HIGH_SPEED, PHASE_HIGH_FORCE, PHASE_SYNCHRONIZING, PHASE_ENGAGING,
 PHASE_RELEASING, PHASE_FAULT) = _take(
    State, 'PHASE_', 'DISABLED HIGH_SPEED HIGH_FORCE SYNCHRONIZING ENGAGING RELEASING FAULT')
PHASE_NAMES = names(State, 'PHASE_')
# torque off (unless "M2 holds"), brake requested; nothing to hold a shift timer for
FAILSAFE_PHASES = (PHASE_DISABLED, PHASE_FAULT)

(FAULT_NONE, FAULT_FEEDBACK_TIMEOUT, FAULT_FEEDBACK_LOST, FAULT_DRIVE_RESTARTED,
 FAULT_FEEDBACK_IMPLAUSIBLE, FAULT_DRIVE_DISABLED, FAULT_BRAKE_NOT_ENGAGED, FAULT_BRAKE_SLIP,
 FAULT_BRAKE_NOT_RELEASED, FAULT_M1_TORQUE_LOST, FAULT_M2_TORQUE_LOST, FAULT_TORQUE_LOST,
 FAULT_SYNC_TIMEOUT, FAULT_ROBOT_ESTOP) = _take(
    State, 'FAULT_', 'NONE FEEDBACK_TIMEOUT FEEDBACK_LOST DRIVE_RESTARTED FEEDBACK_IMPLAUSIBLE '
    'DRIVE_DISABLED BRAKE_NOT_ENGAGED BRAKE_SLIP BRAKE_NOT_RELEASED M1_TORQUE_LOST '
    'M2_TORQUE_LOST TORQUE_LOST SYNC_TIMEOUT ROBOT_ESTOP')
FAULT_NAMES = names(State, 'FAULT_')

REACTION_NONE, REACTION_FAIL_SAFE, REACTION_M2_HOLDS = _take(
    State, 'REACTION_', 'NONE FAIL_SAFE M2_HOLDS')
REACTION_NAMES = names(State, 'REACTION_')
