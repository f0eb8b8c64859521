"""The interface's constants, taken from the generated messages: dsdm_msgs/msg/*.msg is their
one home (Command.MODE_*, State.PHASE_*, State.FAULT_*, State.REACTION_*). Importing the
generated message classes does not import rclpy, so the pure modules use them from here.
"""
from __future__ import annotations

from dsdm_msgs.msg import Command, State


def names(cls, prefix: str) -> dict[int, str]:
    """{value: NAME} of the constants PREFIX_NAME of a generated message class."""
    return {getattr(cls, k): k[len(prefix):] for k in dir(cls)
            if k.startswith(prefix) and k.isupper()}


MODE_HIGH_SPEED = Command.MODE_HIGH_SPEED     # brake open, tau_d -> M1, ratio R1
MODE_HIGH_FORCE = Command.MODE_HIGH_FORCE     # brake closed, tau_d -> M2, ratio R2
MODE_NAMES = names(Command, 'MODE_')

PHASE_DISABLED = State.PHASE_DISABLED
PHASE_HIGH_SPEED = State.PHASE_HIGH_SPEED
PHASE_HIGH_FORCE = State.PHASE_HIGH_FORCE
PHASE_SYNCHRONIZING = State.PHASE_SYNCHRONIZING
PHASE_ENGAGING = State.PHASE_ENGAGING
PHASE_RELEASING = State.PHASE_RELEASING
PHASE_FAULT = State.PHASE_FAULT
PHASE_NAMES = names(State, 'PHASE_')

FAULT_NONE = State.FAULT_NONE
FAULT_FEEDBACK_TIMEOUT = State.FAULT_FEEDBACK_TIMEOUT
FAULT_FEEDBACK_LOST = State.FAULT_FEEDBACK_LOST
FAULT_DRIVE_RESTARTED = State.FAULT_DRIVE_RESTARTED
FAULT_FEEDBACK_IMPLAUSIBLE = State.FAULT_FEEDBACK_IMPLAUSIBLE
FAULT_DRIVE_DISABLED = State.FAULT_DRIVE_DISABLED
FAULT_BRAKE_NOT_ENGAGED = State.FAULT_BRAKE_NOT_ENGAGED
FAULT_BRAKE_SLIP = State.FAULT_BRAKE_SLIP
FAULT_BRAKE_NOT_RELEASED = State.FAULT_BRAKE_NOT_RELEASED
FAULT_M1_TORQUE_LOST = State.FAULT_M1_TORQUE_LOST
FAULT_M2_TORQUE_LOST = State.FAULT_M2_TORQUE_LOST
FAULT_TORQUE_LOST = State.FAULT_TORQUE_LOST
FAULT_SYNC_TIMEOUT = State.FAULT_SYNC_TIMEOUT
FAULT_NAMES = names(State, 'FAULT_')

REACTION_NONE = State.REACTION_NONE
REACTION_FAIL_SAFE = State.REACTION_FAIL_SAFE
REACTION_M2_HOLDS = State.REACTION_M2_HOLDS
REACTION_NAMES = names(State, 'REACTION_')
