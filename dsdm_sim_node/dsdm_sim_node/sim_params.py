"""The sim's parameters (`sim.*`): the schema of dsdm_driver (plant.*, driver.*) extended with
the section only dsdm_sim_node reads. No ROS imports.

`SCHEMA` validates plant.*, driver.* and sim.* (the experiment runner passes driver overrides
through it); the sim node itself reads SECTIONS = ('plant', 'sim').

Several actuators per node (issue 13): a sim node with `actuators: [a, b]` gives each joint the
unprefixed values overlaid with its own `<joint>.plant.*` / `<joint>.sim.*` (params.load_joints);
SIM_LOOP_KEYS are the keys one loop serves for every joint, so they may not differ per joint.
"""
from __future__ import annotations

from typing import Any, Mapping, Optional

from dsdm_driver import params as P
from dsdm_driver.params import bool_param as _b
from dsdm_driver.params import float_param as _f
from dsdm_driver.params import int_param as _i
from dsdm_driver.params import str_param as _s

from .faults import FAULT_TYPES, MOTORS

__all__ = ['SimParams', 'SIM_SPECS', 'SCHEMA', 'SECTIONS', 'SIM_LOOP_KEYS', 'sim_params',
           'load_defaults']

SECTIONS = ('plant', 'sim')
# one loop (lockstep or DeadlineLoop), one /clock and one thread serve every joint of a node:
# these are the same for all of them (sim.substeps, the plant and the rest may differ per joint)
SIM_LOOP_KEYS = ('sim.pacing', 'sim.rate', 'sim.publish_clock', 'sim.rt_priority',
                 'sim.cpu_affinity', 'sim.lockstep_timeout')

SIM_SPECS = (
    _s('sim.pacing', 'realtime: 1 kHz on absolute deadlines; lockstep: wait for each answer',
       ('realtime', 'lockstep')),
    _f('sim.rate', 'Hz', 'simulation and feedback rate', 10.0, 10000.0),
    _i('sim.substeps', '-', 'integration sub-steps per period', 10, 10000),
    _f('sim.truth_rate', 'Hz', 'dsdm/sim/truth publication rate (>= sim.rate: every step; '
       '0 = none)', 0.0, 1e5),
    _f('sim.effort_timeout', 's', 'drive watchdog: no effort -> zero torque, brake engaged',
       0.0, 10.0, low_open=True, runtime=True),
    _f('sim.lockstep_timeout', 's', 'lockstep: wall time to wait for an answer before stepping '
       'without one', 0.0, 60.0, low_open=True, runtime=True),
    _b('sim.brake_sensed', 'feedback reports the sensed brake state'),
    _f('sim.velocity_filter_cutoff', 'Hz', 'first-order filter on finite-difference velocity '
       '(0 = raw)', 0.0, 1e5),
    _f('sim.velocity_filter_tau', 's', 'drive-side first-order filter of the published '
       'velocities (after velocity_filter_cutoff), time constant; positions are not filtered '
       '(0 = off)', 0.0, 10.0),
    _f('sim.velocity_noise', 'rad/s', 'std of noise on velocity estimates', 0.0, 1e4),
    _i('sim.encoder_noise_ticks', 'ticks', 'uniform +-N tick noise on encoder angles', 0, 1000),
    _i('sim.latency_periods', '-', 'feedback delayed by this many periods', 0, 1000),
    _i('sim.seed', '-', 'noise seed', 0, (1 << 31) - 1),
    _s('sim.scenario', 'scenario name in config/scenarios, or a path; empty = free motion'),
    _b('sim.publish_clock', 'publish /clock (lockstep)'),
    _i('sim.rt_priority', '-', 'SCHED_FIFO priority of the realtime loop thread (0 = the normal '
       'scheduler); applied when permitted, else one warning', 0, 99),
    _s('sim.cpu_affinity', 'CPUs the sim process runs on in realtime pacing, every thread of '
       'it: "" = as started, "0", "0,2", "2-3"'),
    # injected fault (one; a scenario's faults: list gives any number; faults.py)
    _s('sim.fault', 'injected fault; empty = none', ('',) + FAULT_TYPES),
    _f('sim.fault_time', 's', 'onset of the injected fault, sim time', 0.0, 1e6),
    _f('sim.fault_duration', 's', 'how long the fault lasts (0 = until the end)', 0.0, 1e6),
    _s('sim.fault_motor', 'motor of an encoder or torque fault', MOTORS),
    _i('sim.fault_ticks', 'counts', 'encoder_jump: size of the jump', -(1 << 30), 1 << 30),
    _i('sim.fault_periods', '-', 'feedback_dropout: missing samples; sequence_gap: sequence '
       'jump; restart: samples without feedback while the drive reboots', 1, 1 << 30),
    _f('sim.fault_delay', 's', 'brake_late: extra engage delay', 0.0, 10.0),
    _f('sim.fault_holding_torque', 'N*m', 'brake_slip: holding torque at M1 while it lasts',
       0.0, 1000.0),
)


SCHEMA = P.SCHEMA.extended(SIM_SPECS, {'sim': 'SimParams'},
                           (P.cpu_list_check('sim.cpu_affinity'),), module=__name__)
SimParams = SCHEMA.sections['sim']           # sim.*, a frozen dataclass from SIM_SPECS


def sim_params(values: Mapping[str, Any]) -> SimParams:
    return SCHEMA.view('sim', values)


def load_defaults(path: Optional[str] = None):
    """(PlantParams, DriverParams, SimParams) of the prototype file (or `path`)."""
    values = SCHEMA.load_file(path or P.default_parameter_file(), ('plant', 'driver', 'sim'))
    return SCHEMA.view('plant', values), SCHEMA.view('driver', values), sim_params(values)
