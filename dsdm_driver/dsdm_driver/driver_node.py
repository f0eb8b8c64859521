"""`ros2 run dsdm_driver node`: the DSDM driver, a lifecycle node running the shift controller.

Several actuators (`actuators` parameter, e.g. [shoulder, elbow, wrist]): one process and one
1 kHz loop for every joint; each joint's topics are prefixed by its name (shoulder/dsdm/command,
shoulder/dsdm/hw/feedback, ...), its services are ~/<joint>/enable and ~/<joint>/clear_fault
(~/enable and ~/clear_fault address every joint), its parameters <joint>.plant.* and
<joint>.driver.* (the unprefixed values of the file are every joint's defaults; the loop-wide
ones, params.LOOP_KEYS, are the same for all); one /diagnostics status per joint. A fault stays
in its joint unless driver.estop_all_joints. Without `actuators`: one unnamed actuator with the
unprefixed topics below, exactly as before.

Topics (relative, so `--ros-args -r __ns:=/arm/j2` namespaces a driver+sim pair):
  subscribes  dsdm/command (Command, COMMAND_QOS), dsdm/hw/feedback (ActuatorFeedback, HW_QOS)
  publishes   dsdm/hw/effort (ActuatorEffort, HW_QOS) and dsdm/state (State, STATE_QOS) every
              control cycle, joint_states (sensor_msgs/JointState) at driver.joint_state_rate,
              /diagnostics (diagnostic_msgs/DiagnosticArray) at 1 Hz
Services:     ~/enable (std_srvs/SetBool), ~/clear_fault (std_srvs/Trigger), and the lifecycle
              services (~/change_state, ~/get_state, ...)

Lifecycle: the application side (dsdm/command, dsdm/state, joint_states, /diagnostics, the
services) exists from start-up, so commanders and monitors can connect before the hardware is.
configure = load and validate `params_file` (plant.* and driver.*, declared as ROS parameters
with descriptors; a bad file or value refuses to configure and names the key), connect the
hardware (dsdm/hw/effort, dsdm/hw/feedback) and start the control loop (control_loop.py), which
answers the hardware with the fail-safe (zero torque, brake engaged) until activated; activate
= torque enabled (unless ~/enable false); deactivate / cleanup / shutdown = the fail-safe effort
is published at once. `driver.autostart` configures and activates at start.
Restart: when the first feedback sample shows the drive disabled while the plant moves, after
it had applied another driver's answers (effort_sequence > 0: its effort watchdog tripped
because the previous driver stopped answering under way; its power-off
brake is then closed), the driver comes up with the torque off (~/enable false: fail-safe
efforts, brake engaged) and stays so until ~/enable true; it then takes over in HIGH_FORCE.

Threads: the executor (this module: services, parameters, lifecycle, the 1 Hz diagnostics)
and the control loop, which alone touches the controller; what the executor asks of it goes
through a Handoff (handoff.py), locked.
"""
from __future__ import annotations

import argparse
import signal
import sys
import threading
import time

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.exceptions import (InvalidParameterTypeException, InvalidParameterValueException,
                              ParameterException)
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.clock import Clock, ClockType
from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn
from rcl_interfaces.msg import ParameterDescriptor
from sensor_msgs.msg import JointState
from std_srvs.srv import SetBool, Trigger

from dsdm_msgs.msg import ActuatorEffort, ActuatorFeedback, Command, State

from . import params as prm
from .control_loop import ControlLoop
from .controller import ShiftController
from .diagnostics import diagnostic_status, loop_window
from .handoff import Handoff
from .joint_channel import JointChannel
from .qos import COMMAND_QOS, HW_QOS, STATE_QOS, writer_qos
from .ros_io import PolledCallbackGroup, PolledSimTime, SignalWake, flush_publishers
from . import ros_joint_params as JP
from .ros_params import (RuntimeValidator, declare_section_parameters, ros_args_error,
                         undeclared_overrides)

SECTIONS = ('plant', 'driver')
NODE_NAME = 'dsdm_driver'
ACTUATORS_DESCRIPTION = ('names of the actuators this driver hosts (joints; none = one, '
                         'unnamed); each joint\'s parameters are <joint>.plant.* / '
                         '<joint>.driver.*, the unprefixed ones its defaults; read at start-up')
REPLY_WAIT_S = 1.0         # how long a service waits for the control loop's answer


class _AppSide:
    """What one joint offers the application from start-up: its state and joint_states
    publishers and its command subscription (topics `<joint>/...`; unprefixed for the single,
    unnamed actuator)."""

    def __init__(self, node, name: str, polled):
        pre = f'{name}/' if name else ''
        self.name = name
        self._state_topic = pre + 'dsdm/state'
        self._state_realtime = False
        self.state_pub = node.create_publisher(State, self._state_topic, writer_qos(STATE_QOS))
        self.joint_pub = node.create_publisher(JointState, pre + 'joint_states', 10)
        # raw: the loop decodes the CDR itself (cdr.COMMAND), and an empty take creates no
        # message
        self.cmd_sub = node.create_subscription(Command, pre + 'dsdm/command', lambda m: None,
                                                COMMAND_QOS, callback_group=polled, raw=True)
        self.torque_enabled = True         # ~/enable while no loop runs (the loop owns it then)

    def use_pacing(self, node, realtime: bool) -> None:
        """On configure: the state writer's history for the pacing (qos.writer_qos). One of
        the other depth is replaced; its readers match the new one at once, and nothing is
        published on it before the loop runs."""
        if realtime != self._state_realtime:
            node.destroy_publisher(self.state_pub)
            self.state_pub = node.create_publisher(State, self._state_topic,
                                                   writer_qos(STATE_QOS, realtime))
            self._state_realtime = realtime


class DriverNode(PolledSimTime, LifecycleNode):
    """The DSDM driver: lifecycle, hardware topics and the 1 kHz loop around one
    ShiftController per actuator."""

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self.declare_parameter(
            'params_file', prm.default_parameter_file(),
            ParameterDescriptor(description='ROS 2 parameter file with the plant.* and driver.* '
                                'sections (read and validated on configure)'))
        self._actuators_error = None       # a bad `actuators`: configure refuses, naming it
        try:
            self.joint_names = JP.declare_actuators(self, ACTUATORS_DESCRIPTION)
        except prm.ParameterError as e:
            self.joint_names, self._actuators_error = (), str(e)
        self._polled = PolledCallbackGroup()
        self._ctrls: list[ShiftController] = []
        self._loop: ControlLoop | None = None
        self._param_cb = None
        self._active = threading.Event()   # lifecycle active (read by the control loop)
        self._hw = []                      # the hardware side: effort publishers, feedback subs
        self._guard = None
        self._timer = None
        self._ros2c_timer = None
        self.sent_effort = 0               # messages published (printed at exit: what a
        self.sent_state = 0                # recorder must have received)
        # the application side lives as long as the node (a commander and monitors can connect
        # before the hardware is); the hardware side is connected on configure
        self._app = [_AppSide(self, n, self._polled) for n in (self.joint_names or ('',))]
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        # ~/enable and ~/clear_fault: every joint; ~/<joint>/... one joint of several
        self.create_service(SetBool, '~/enable', lambda q, r: self._on_enable(q, r, None))
        self.create_service(Trigger, '~/clear_fault',
                            lambda q, r: self._on_clear_fault(q, r, None))
        for i, name in enumerate(self.joint_names):
            self.create_service(SetBool, f'~/{name}/enable',
                                lambda q, r, i=i: self._on_enable(q, r, i))
            self.create_service(Trigger, f'~/{name}/clear_fault',
                                lambda q, r, i=i: self._on_clear_fault(q, r, i))
        # ~/change_state: a transition not possible from the current state is refused with a
        # message (rclpy 7.1.6 raises RCLError out of the service callback, which ends spin)
        self._lifecycle_change_state = self._service_change_state.callback
        self._service_change_state.callback = self._on_change_state

    # ---- parameters ---------------------------------------------------------------------------
    def _file_values(self) -> dict:
        """The params_file's sections for this node, flat (ParameterError if unreadable)."""
        return prm.read_parameter_file(self.get_parameter('params_file').value,
                                       self.get_fully_qualified_name())

    def uses_sim_time(self) -> bool:
        """use_sim_time now (it may be changed at run time)."""
        return bool(self.get_parameter('use_sim_time').value)

    def autostart_requested(self) -> bool:
        """driver.autostart from a command-line override or the parameter file (peeked before
        configure; an unreadable file makes configure fail with the reason)."""
        ov = self._parameter_overrides.get('driver.autostart')
        if ov is not None:
            return bool(ov.value)
        try:
            flat = self._file_values()
        except prm.ParameterError:
            return True
        v = flat.get('driver.autostart', True)
        return v if isinstance(v, bool) else True

    def _load_parameters(self):
        """({joint: values}, None) or (None, reason). Declares the parameters on the first
        success: plant.* / driver.* (one actuator), or the loop-wide driver.* and every joint's
        <joint>.plant.* / <joint>.driver.* (several)."""
        path = self.get_parameter('params_file').value
        names = self.joint_names
        if self._actuators_error:
            return None, self._actuators_error
        try:
            if names:
                return self._load_joint_parameters(), None
            file_values = prm.load_parameter_file(path, SECTIONS,
                                                  node_fqn=self.get_fully_qualified_name())
        except prm.ParameterError as e:
            return None, str(e)
        try:
            if self.has_parameter('plant.r1'):
                # declared by an earlier configure: the declared values (command line, runtime
                # changes) are in force; validate them again
                current = {s.name: self.get_parameter(s.name).value
                           for s in prm.SCHEMA.section_specs(SECTIONS)}
                return {'': prm.SCHEMA.validate_set(current, SECTIONS)}, None
            values = declare_section_parameters(self, prm.SCHEMA, SECTIONS, file_values)
            unknown = undeclared_overrides(self, SECTIONS)
            if unknown:
                return None, (f"unknown parameter(s) {', '.join(unknown)} (from --params-file "
                              'or -p): not parameters of dsdm_driver (see --help)')
            return {'': values}, None
        except (prm.ParameterError, InvalidParameterTypeException,
                InvalidParameterValueException, ParameterException) as e:
            return None, f'{path} with the command-line overrides: {e}'

    def _load_joint_parameters(self) -> dict:
        """Several actuators: every joint's values (the params_file's sections for this node,
        -p and --params-file over them; errors name the prefixed key), declared
        (ros_joint_params.py, as the sim does)."""
        names = self.joint_names
        specs = prm.SCHEMA.section_specs(SECTIONS)
        if self.has_parameter(f'{names[0]}.plant.r1'):
            # declared by an earlier configure: the declared values are in force
            return {j: prm.SCHEMA.validate_set(
                {s.name: self.get_parameter(s.name if s.name in prm.LOOP_KEYS else
                                            f'{j}.{s.name}').value for s in specs}, SECTIONS)
                for j in names}
        _shared, by_joint = JP.declare_joint_parameters(self, prm.SCHEMA, SECTIONS, names,
                                                        prm.LOOP_KEYS)
        unknown = JP.undeclared_joint_overrides(self, SECTIONS, names, prm.LOOP_KEYS)
        if unknown:
            raise prm.ParameterError(f"unknown parameter(s) {', '.join(unknown)} (from "
                                     '--params-file or -p): not parameters of dsdm_driver')
        return by_joint

    def _on_parameters_changed(self, joint: str, values) -> None:
        """A validated runtime change (executor thread): to that joint's loop channel."""
        names = self.joint_names or ('',)
        if self._loop is not None:
            self._loop.channels[names.index(joint)].handoff.post_params(
                prm.driver_params(values))

    # ---- lifecycle ----------------------------------------------------------------------------
    def on_configure(self, state) -> TransitionCallbackReturn:
        by_joint, err = self._load_parameters()
        if by_joint is None:
            self.get_logger().error(f'cannot configure: {err}')
            return TransitionCallbackReturn.FAILURE
        # wakes the loop for requests; commands that arrived while unconfigured are taken now
        self._guard = self.create_guard_condition(lambda: None, callback_group=self._polled)
        channels = []
        for app in self._app:
            values = by_joint[app.name]
            drv = prm.driver_params(values)
            ctrl = ShiftController(prm.plant_params(values), drv)
            pre = f'{app.name}/' if app.name else ''
            realtime = drv.pacing == 'realtime'
            app.use_pacing(self, realtime)
            # hardware interface (a plain publisher: the fail-safe must go out in every state)
            effort_pub = self.create_publisher(ActuatorEffort, pre + 'dsdm/hw/effort',
                                               writer_qos(HW_QOS, realtime))
            fb_sub = self.create_subscription(ActuatorFeedback, pre + 'dsdm/hw/feedback',
                                              lambda m: None, HW_QOS,
                                              callback_group=self._polled, raw=True)
            self._hw += [effort_pub, fb_sub]
            channels.append(JointChannel(app.name, ctrl, drv, Handoff(wake=self._guard.trigger),
                                         effort_pub, app.state_pub, app.joint_pub, app.cmd_sub,
                                         fb_sub, self.get_logger(), app.torque_enabled))
        self._ctrls = [ch.ctrl for ch in channels]
        drv = channels[0].drv
        if self.joint_names:
            # a joint's own <joint>.driver.* at runtime; the unprefixed ones were the joints'
            # defaults at start, the loop-wide ones are read once: both refused at runtime
            self._param_cb = [self.add_on_set_parameters_callback(JP.refuse_shared_runtime(
                prm.SCHEMA, SECTIONS, self.joint_names, prm.LOOP_KEYS, False)), *(
                self.add_on_set_parameters_callback(JP.JointRuntimeValidator(
                    j, prm.SCHEMA, by_joint[j], SECTIONS,
                    lambda v, j=j: self._on_parameters_changed(j, v)))
                for j in self.joint_names)]
        else:
            self._param_cb = [self.add_on_set_parameters_callback(RuntimeValidator(
                prm.SCHEMA, by_joint[''], SECTIONS,
                lambda v: self._on_parameters_changed('', v)))]
        self._timer = self.create_timer(1.0, self._publish_diagnostics)
        self._loop = ControlLoop(self, channels, drv, self._guard, self._active.is_set,
                                 drv.estop_all_joints, self._polled)
        ros2c = self._loop.ros2c
        if ros2c is not None:
            self._hw += ros2c.entities()
            if ros2c.sub is not None:
                # on the wall clock: a lockstep sim's clock stands still when the commands stop
                self._ros2c_timer = self.create_timer(
                    1.0, lambda: ros2c.check(self._loop.channels[0].drv.command_timeout),
                    clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._loop.start()
        joints = (f'{len(channels)} actuators ({", ".join(self.joint_names)}), '
                  if self.joint_names else '')
        self.get_logger().info(
            f"configured from {self.get_parameter('params_file').value}: {joints}pacing "
            f'{drv.pacing}' + (f' at {drv.control_rate:g} Hz' if drv.pacing == 'realtime'
                               else '') + ', torque off until activated')
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state) -> TransitionCallbackReturn:
        self._active.set()
        on = self._enable_state()
        self.get_logger().info('active: torque enabled' if all(on) else
                               'active: torque disabled by ~/enable' if not any(on) else
                               'active: torque enabled on ' + ', '.join(
                                   a.name for a, e in zip(self._app, on) if e))
        return TransitionCallbackReturn.SUCCESS

    def on_deactivate(self, state) -> TransitionCallbackReturn:
        self._active.clear()
        if self._loop is not None:
            self._loop.failsafe_now()
        self.get_logger().info('inactive: zero torque, brake engaged')
        return TransitionCallbackReturn.SUCCESS

    def on_cleanup(self, state) -> TransitionCallbackReturn:
        self.teardown()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state) -> TransitionCallbackReturn:
        self.teardown()
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state) -> TransitionCallbackReturn:
        self.teardown()
        return TransitionCallbackReturn.SUCCESS

    def _enable_state(self) -> list:
        if self._loop is not None:
            return [ch.torque_enabled for ch in self._loop.channels]
        return [a.torque_enabled for a in self._app]

    def teardown(self) -> None:
        """Stop the loop (fail-safe effort out first), disconnect the hardware side. A publisher
        whose sender is still blocked in DDS is destroyed only once that publish returns
        (ros_io.OutputSender publishes under the handle's guard)."""
        self._active.clear()
        loop = self._loop
        if loop is not None:
            loop.failsafe_now()
            if not loop.stop():
                self.get_logger().warn('a publish is still blocked in DDS at shutdown; its '
                                       'publisher goes away when it returns')
            loop.publish_failsafe()
            for app, ch in zip(self._app, loop.channels):
                app.torque_enabled = ch.torque_enabled
                e, st = ch.output.sent_counts()
                self.sent_effort += e
                self.sent_state += st
            flush_publishers(self.context, [ch.effort_pub for ch in loop.channels], 3.0)
            self._loop = None
        for cb in self._param_cb or ():
            self.remove_on_set_parameters_callback(cb)
        self._param_cb = None
        for timer in (self._timer, self._ros2c_timer):
            if timer is not None:
                self.destroy_timer(timer)
        self._timer = self._ros2c_timer = None
        for entity in self._hw:
            (self.destroy_publisher if hasattr(entity, 'publish') else
             self.destroy_subscription)(entity)
        if self._guard is not None:
            self.destroy_guard_condition(self._guard)
            self._guard = None
        self._hw = []
        self._ctrls = []

    def _on_change_state(self, req, resp):
        tid, label = req.transition.id, req.transition.label
        possible = {t[0]: t[1] for t in self._state_machine.available_transitions}
        if label:
            tid = next((i for i, name in possible.items() if name == label), None)
        if tid not in possible:
            state = self._state_machine.current_state[1]
            self.get_logger().warn(
                f"~/change_state refused: transition {label or req.transition.id!r} is not "
                f"possible in state '{state}' (possible: {', '.join(possible.values())})")
            resp.success = False
            return resp
        req.transition.id, req.transition.label = tid, ''
        return self._lifecycle_change_state(req, resp)

    # ---- services (executor thread; the loop answers) -----------------------------------------
    def _targets(self, index):
        """The joint indices a service call addresses: one, or every joint (index None)."""
        return range(len(self._app)) if index is None else (index,)

    def _on_enable(self, req, resp, index=None):
        on = bool(req.data)
        if self._loop is None or not self._loop.running:
            for i in self._targets(index):
                self._app[i].torque_enabled = on
            resp.success = True
            resp.message = (f"torque {'enabled' if on else 'disabled'}; the node is not "
                            'active: takes effect on activate')
        else:
            resp.success, resp.message = self._ask(index, 'enable', (on,))
            if resp.success and not self._active.is_set():
                resp.message += ' (takes effect on activate)'
        self.get_logger().info(f'~/enable: {resp.message}')
        return resp

    def _on_clear_fault(self, req, resp, index=None):
        if self._loop is None or not self._loop.running:
            resp.success, resp.message = False, 'not configured'
            return resp
        resp.success, resp.message = self._ask(index, 'clear_fault', ())
        self.get_logger().info(f'~/clear_fault: {resp.message}')
        return resp

    def _ask(self, index, kind: str, args) -> tuple[bool, str]:
        """A request to the loop for one joint or every joint; (all succeeded, the answers)."""
        chans = self._loop.channels
        replies = [chans[i].handoff.request(kind, args, (False, 'the control loop did not '
                                                          'answer')) for i in self._targets(index)]
        answers = [r.wait(REPLY_WAIT_S) for r in replies]
        return all(ok for ok, _ in answers), '; '.join(text for _, text in answers)

    # ---- diagnostics (1 Hz, executor thread) --------------------------------------------------
    def diagnostics_values(self, ch, window_figures=None) -> dict:
        loop, ctrl = self._loop, ch.ctrl
        head = {'pacing': ctrl.drv.pacing, 'lifecycle_active': self._active.is_set()}
        if ch.name:
            head['joint'] = ch.name
        extra = {}
        extra['sent_effort'], extra['sent_state'] = ch.output.sent_counts()
        tx = loop.sender
        if tx is not None:   # realtime: the sender thread (efforts replaced, dropped)
            extra.update({'output_tx_replaced_efforts': tx.replaced,
                          'output_tx_dropped': tx.dropped,
                          'output_tx_max_publish': tx.max_publish_s})
        if tx is not None and ch.name:   # several joints: this joint's own sample count
            extra.update({'joint_cycles_without_sample': ch.fresh[0],
                          'joint_cycles_with_one_sample': ch.fresh[1],
                          'joint_cycles_with_several_samples': ch.fresh[2]})
        extra['effort_publishers'] = self._check_rivals(ch)
        extra['drive_connected'] = self._check_drive(ch)
        return ch.diag.values(time.monotonic(), loop, ch.ctrl, head, extra, ch.output,
                              window_figures)

    def _check_drive(self, ch) -> bool:
        """Whether feedback flows and the drive applies our efforts; while it does not, say
        what is missing (after 1 s, then every 5 s), and when it comes."""
        now = time.monotonic()
        if ch.samples and ch.drive_answers:
            if ch.waiting_since is not None:
                self.get_logger().info(
                    f'{ch.prefix}drive connected after {now - ch.waiting_since:.1f} s: its '
                    'feedback flows and it applies the efforts')
                ch.waiting_since = None
            return True
        if ch.waiting_since is None:
            ch.waiting_since, ch.next_wait_log = now, now + 1.0
        if now >= ch.next_wait_log:
            ch.next_wait_log = now + 5.0
            effort, feedback = ch.effort_pub.topic_name, ch.fb_sub.topic_name
            if not ch.samples:
                n = self.count_publishers(feedback)
                what = (f'nobody publishes {feedback}: is the drive bridge (or dsdm_sim_node) '
                        'running in this namespace?' if n == 0 else
                        f'{n} publisher(s) on {feedback}, but no sample has arrived (QoS: '
                        'reliable, keep-last 10)')
            else:
                what = (f'its feedback flows, but it has not applied an effort yet '
                        f'(effort_sequence -1; {self.count_subscribers(effort)} subscriber(s) '
                        f'on {effort})')
            self.get_logger().warn(f'{ch.prefix}waiting for the drive for '
                                   f'{now - ch.waiting_since:.0f} s: {what}; the torque stays '
                                   'off')
        return False

    def _check_rivals(self, ch) -> int:
        """Publishers on the joint's dsdm/hw/effort (1 = us): another driver (or a replay)
        commanding the same drive is reported once when it appears, and in /diagnostics
        (ERROR)."""
        topic = ch.effort_pub.topic_name
        n = self.count_publishers(topic)
        if n > 1 and ch.rivals <= 1:
            self.get_logger().error(
                f'{n - 1} other publisher(s) on {topic}: another driver (or a replay) commands '
                'this drive; the drive obeys whichever effort comes last')
        elif n <= 1 < ch.rivals:
            self.get_logger().info(f'{topic}: the other publisher is gone')
        ch.rivals = n
        return n

    def _publish_diagnostics(self) -> None:
        if self._loop is None:
            return
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        fqn = self.get_fully_qualified_name()
        window = loop_window(self._loop, self._loop.drv.control_rate)   # once: one loop
        for ch in self._loop.channels:
            name = f'{fqn}: DSDM driver' + (f' {ch.name}' if ch.name else '')
            hw = self.get_namespace() + (f'/{ch.name}' if ch.name else '')
            arr.status.append(diagnostic_status(name, hw.replace('//', '/'),
                                                self.diagnostics_values(ch, window)))
        self._diag_pub.publish(arr)

    def close(self) -> None:
        """At exit: the loop stopped (fail-safe out), the state stream flushed to its readers."""
        try:
            self.teardown()
        except Exception:  # noqa: BLE001 - shutting down anyway
            pass
        flush_publishers(self.context, [a.state_pub for a in self._app], 3.0)


# ------------------------------------------------------------------------------------------------
def _usage() -> str:
    lines = ['parameters (plant.* and driver.* from the file named by params_file; any of them '
             'can be overridden with -p name:=value):',
             f'  params_file  ROS 2 parameter file (default: {prm.default_parameter_file()})']
    for s in prm.SCHEMA.section_specs(SECTIONS):
        rt = ' (runtime)' if s.runtime else ''
        lines.append(f'  {s.name}  {s.describe()}{rt}')
    return '\n'.join(lines)


def _parser() -> argparse.ArgumentParser:
    return argparse.ArgumentParser(
        prog='ros2 run dsdm_driver node',
        usage='%(prog)s [-h] [--ros-args [-p NAME:=VALUE] [--params-file FILE] '
              '[-r __ns:=/NS] ...]',
        description='DSDM actuator driver: the seed\'s shift controller at 1 kHz behind '
                    'dsdm/command and dsdm/state, talking to the drives (or dsdm_sim_node) on '
                    'dsdm/hw/feedback and dsdm/hw/effort. A lifecycle node; with '
                    'driver.autostart it configures and activates itself.',
        epilog=_usage(), formatter_class=argparse.RawDescriptionHelpFormatter)


# [s] the main thread's spin timeout: what it serves wakes it (SignalWake: the signals too), so
# it only bounds the idle wake-ups; with use_sim_time it also bounds how stale the ROS clock is
# while no control loop polls /clock
IDLE_SPIN_S = 1.0
SIM_TIME_SPIN_S = 0.1


def _interrupt(signum, frame):
    raise KeyboardInterrupt


def main(argv=None):
    argv = list(sys.argv if argv is None else argv)
    try:
        user_args = rclpy.utilities.remove_ros_args(argv)[1:]
    except _rclpy.RCLInvalidROSArgsError as e:
        print(f'dsdm_driver: error: {ros_args_error(argv, e)}', file=sys.stderr)
        return 2
    _parser().parse_args(user_args)
    # SIGINT / SIGTERM end the spin in this thread while the context is still up, so that the
    # fail-safe effort (zero torque, brake engaged) is published before the node goes away
    rclpy.init(args=argv, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    signal.signal(signal.SIGINT, _interrupt)
    signal.signal(signal.SIGTERM, _interrupt)
    node = None
    waker = None
    executor = SingleThreadedExecutor()
    try:
        node = DriverNode()
        executor.add_node(node)
        waker = SignalWake(node)          # SIGINT / SIGTERM (_interrupt) end a long spin at once
        if node.autostart_requested():
            if node.trigger_configure() != TransitionCallbackReturn.SUCCESS:
                return 2          # the reason, naming the key, is logged by on_configure
            node.trigger_activate()
        while rclpy.ok():
            # services, parameters, transitions and timers wake the spin; with use_sim_time
            # /clock is polled here too while no control loop runs (ros_io.PolledSimTime)
            executor.spin_once(timeout_sec=SIM_TIME_SPIN_S if node.uses_sim_time()
                               else IDLE_SPIN_S)
            node.poll_sim_time()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if waker is not None:
            waker.close()     # before the node goes (its guard condition)
        if node is not None:
            node.close()
            executor.remove_node(node)
            node.destroy_node()
            print(f'[driver] sent_effort={node.sent_effort} sent_state={node.sent_state}',
                  flush=True)
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
