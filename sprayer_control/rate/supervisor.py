"""The rate loop's policy: conditioned speed, sections, pressure and rate in, the flow loop's
setpoint (and the setpoints ahead) out, with the nozzles' window and the health.

ROS-free. :class:`RateSupervisor` wraps a :class:`~sprayer_control.flow.supervisor.
FlowSupervisor` (the flow GPC, or the baseline PI through the same supervisor) and a
:class:`~sprayer_control.rate.controller.RateController`. The ``rate_controller`` node and
the ROS-free field pass (:mod:`sprayer_sim.loops.rate_loop`) both call it.

Speed: the primary source (a TwistStamped or Odometry topic, or a simulated constant for
stationary tests), then the fallback source when the primary is stale, unless it disagreed
with the primary the last time both were known; with neither the valve holds and the health
is ERROR. Reversing, the valve holds. Sections: one state per section; a stale stream keeps
the last states (the section valves keep theirs) and WARNs. Pose (for the prescription
map): conditioned like a measurement (frames, NaN, stamps, a jump faster than the vehicle
can go); a stale pose is not used: the map's rate gives way to ``target_rate_lha``, WARN.
The pose comes from ``vehicle/odom`` or (``pose_source`` gnss) from a GNSS fix and heading
(:class:`~sprayer_control.field.gnss.GnssPose`) in the field's local frame; a lost fix is a
stale pose, and the health says the fix is lost (:meth:`RateSupervisor.pose_lost`: what a
section controller holds its sections on).
"""

from collections import deque
from dataclasses import dataclass, replace
import math

import numpy as np

from sprayer_control.common.conditioning import Conditioner, planar_distance, SignalRules
from sprayer_control.common.health import ERROR, Health, OK, WARN
from sprayer_control.common.params import merged, ParamSpec, Reconfigurable
from sprayer_control.rate.farm_files import read_prescription, wgs84_centre
from sprayer_control.field.geodesy import LocalFrame
from sprayer_control.field.gnss import GNSS_PARAMS, GnssPose
from sprayer_control.flow.controller import FLOW_CONTROLLER_PARAMS, FlowController
from sprayer_control.flow.schedule import (DesignSchedule, OperatingPointSchedule,
                                           SCHEDULE_PARAMS)
from sprayer_control.flow.supervisor import (FlowSupervisor, NO_SETPOINT_MESSAGE, PRESSURE_PARAMS,
                                             pressure_rules)
from sprayer_control.rate.application import KMH_PER_MS, rate_lha
from sprayer_control.rate.console import Console, CONSOLE_PARAMS
from sprayer_control.rate.controller import RATE_PARAMS, RateController
from sprayer_control.rate.feedforward import (FEEDFORWARD_PARAMS, FeedforwardFlowController,
                                              ValveMap)
from sprayer_control.rate.nozzles import safe_speed_window_kmh
from sprayer_control.rate.preview import NozzleClock, PREVIEW_PARAMS

INPUT_PARAMS = (
    ParamSpec('speed_source', 'twist', 'Ground speed from: twist (geometry_msgs/TwistStamped), '
              'odometry (nav_msgs/Odometry, whose pose also places the prescription map) or '
              'simulated (simulated_speed_kmh, for stationary tests).',
              choices=('twist', 'odometry', 'simulated'), read_only=True),
    ParamSpec('simulated_speed_kmh', 8.0, 'Speed used with speed_source simulated [km/h].',
              lo=0.0, hi=100.0),
    ParamSpec('fallback_speed', False, 'Use the fallback speed topic (a radar or wheel speed, '
              'TwistStamped) while the primary is stale.', read_only=True),
    ParamSpec('speed_scale', 1.0, 'Calibration factor of the primary speed source: the speed '
              'used is its reading times this (sprayer-calibrate speed --displayed-m; the '
              'plausibility rules see the reading) [1].', lo=0.5, hi=2.0),
    ParamSpec('fallback_speed_scale', 1.0, 'The same factor for the fallback speed source '
              '[1].', lo=0.5, hi=2.0),
    ParamSpec('max_speed_kmh', 60.0, 'Speeds above this are implausible and discarded '
              '[km/h].', lo=0.1, hi=500.0),
    ParamSpec('max_accel_m_s2', 5.0, 'Speed readings that change faster than this are '
              'implausible and discarded [m/s²]; 0 for no rate rule.', lo=0.0, hi=1e3),
    ParamSpec('speed_timeout_s', 0.5, 'A speed older than this is stale [s].', lo=1e-3,
              hi=3600.0),
    ParamSpec('fallback_tolerance_pct', 10.0, 'The fallback speed disagrees with the primary '
              'when they differ by more than this share of the primary (or '
              'fallback_tolerance_kmh, the larger): WARN, and it is not used while the '
              'primary is stale until they agree again [%].', lo=0.0, hi=100.0),
    ParamSpec('fallback_tolerance_kmh', 0.5, 'The smallest difference that counts as a '
              'disagreement of the two speed sources [km/h].', lo=0.0, hi=100.0),
    ParamSpec('vehicle_frame_id', 'base_link', 'The vehicle\'s frame: the header.frame_id of '
              'vehicle/twist and vehicle/fallback_twist and the child_frame_id of vehicle/odom '
              'must be this; others are refused (wrong_source).'),
    ParamSpec('map_frame_id', 'map', 'The prescription map\'s frame: the header.frame_id of '
              'vehicle/odom must be this for its pose to be used; others are refused.'),
    ParamSpec('pose_timeout_s', 1.0, 'A vehicle pose older than this is stale: the map\'s rate '
              'is not used (target_rate_lha instead), WARN [s].', lo=1e-3, hi=3600.0),
    ParamSpec('pose_tolerance_m', 1.0, 'A pose farther from the last one than max_speed_kmh '
              'allows over the time between their stamps, plus this, is an implausible jump '
              'and refused (rate) [m].', lo=0.0, hi=1e4),
    ParamSpec('sections_timeout_s', 2.0, 'Section states older than this are stale: the last '
              'ones are kept and /diagnostics WARNs [s].', lo=1e-3, hi=3600.0),
    ParamSpec('resume_hold_s', 1.0, 'When regulation resumes (sections back on, speed back '
              'above the threshold) the valve holds where it was for this long, while the '
              'flowmeter catches up with the flow the nozzles already pass [s].', lo=0.0,
              hi=60.0),
    ParamSpec('prescription_file', '', 'Prescription map: a GeoJSON FeatureCollection of '
              'zones with a rate_lha property, in map_frame_id (x east, y north, metres) or, '
              'with a field_origin, in WGS 84; a shapefile (.shp with its .prj) or ISO '
              '11783-10 task data (a folder or its TASKDATA.XML) with a field_origin; empty '
              'for none (then target_rate_lha or rate/target).', read_only=True),
    ParamSpec('pose_source', 'odometry', 'The vehicle pose from: odometry (vehicle/odom, in '
              'map_frame_id) or gnss (gnss/fix and a heading, projected around the '
              'field_origin, the lever arm applied).', choices=('odometry', 'gnss'),
              read_only=True),
    ParamSpec('field_origin', 'none', 'The origin of the local frame (a transverse Mercator '
              'on WGS 84, docs/farm-files.md): none (files hold local metres), parameters '
              '(origin_lat_deg, origin_lon_deg) or prescription (the centre of the WGS 84 '
              'prescription file\'s bounds).', choices=('none', 'parameters', 'prescription'),
              read_only=True),
    ParamSpec('origin_lat_deg', 0.0, 'Field origin latitude, WGS 84 [deg].', lo=-85.0,
              hi=85.0, read_only=True),
    ParamSpec('origin_lon_deg', 0.0, 'Field origin longitude, WGS 84 [deg].', lo=-180.0,
              hi=180.0, read_only=True),
) + GNSS_PARAMS + PRESSURE_PARAMS

#: Every parameter of the rate loop: the flow law's, the rate layer's, the flow model's
#: schedule over the section states, the preview's, the inputs' and the console's.
RATE_LOOP_PARAMS = (FLOW_CONTROLLER_PARAMS + RATE_PARAMS + SCHEDULE_PARAMS + PREVIEW_PARAMS +
                    FEEDFORWARD_PARAMS + INPUT_PARAMS + CONSOLE_PARAMS)

#: Section messages the rate loop takes between two of its instants, each at its own stamp:
#: a section control stepping up to this many times per rate period (or as many messages
#: queued while the loop stalled); more, and the oldest of them are not seen.
SECTION_MESSAGES = 256

#: A target rate is a dose: finite and >= 0 [l/ha].
RATE_RULES = SignalRules('target rate', 'l/ha', lo=0.0, hi=1e5, max_skew_s=math.inf)


def flow_config(config):
    """The flow law's share of a rate-loop parameter dict (its FLOW_CONTROLLER_PARAMS)."""
    return {spec.name: config[spec.name] for spec in FLOW_CONTROLLER_PARAMS}


def speed_rules(config, name='ground speed'):
    """The :class:`SignalRules` of a speed [m/s] (reversing is negative), in the vehicle's
    frame."""
    top = config['max_speed_kmh'] / KMH_PER_MS
    return SignalRules(name, 'm/s', lo=-top, hi=top, max_rate_per_s=config['max_accel_m_s2'],
                       max_skew_s=config['max_stamp_skew_s'], timeout_s=config['speed_timeout_s'],
                       sources=(config['vehicle_frame_id'],))


def pose_rules(config):
    """The :class:`SignalRules` of the vehicle's pose ``(x [m], y [m], heading [rad])`` in the
    map's frame (the source is the pair (frame, child frame)): it moves no faster than
    ``max_speed_kmh``, give or take ``pose_tolerance_m``."""
    return SignalRules('vehicle pose', 'm, m, rad', length=3,
                       max_rate_per_s=config['max_speed_kmh'] / KMH_PER_MS,
                       rate_tolerance=config['pose_tolerance_m'], distance=planar_distance,
                       max_skew_s=config['max_stamp_skew_s'], timeout_s=config['pose_timeout_s'],
                       sources=((config['map_frame_id'], config['vehicle_frame_id']),))


def sections_rules(config, count):
    """The :class:`SignalRules` of the section states: ``count`` bools, left to right (any
    number of sections), so staleness and stamps follow the same rules as every other
    input and a list of another length is refused ('wrong_length')."""
    return SignalRules('section states', '1 (open) / 0 (closed)', length=count,
                       max_skew_s=config['max_stamp_skew_s'],
                       timeout_s=config['sections_timeout_s'])


def field_frame(config):
    """The field's :class:`~sprayer_control.field.geodesy.LocalFrame` by ``field_origin``
    (None: none); ValueError when ``pose_source`` gnss has no origin."""
    origin = config['field_origin']
    if origin == 'none':
        if config['pose_source'] == 'gnss':
            raise ValueError('pose_source gnss needs a field_origin (parameters or '
                             'prescription) to project the fix around')
        return None
    if origin == 'prescription':
        if not config['prescription_file']:
            raise ValueError('field_origin prescription needs a prescription_file')
        return LocalFrame(*wgs84_centre(config['prescription_file']))
    return LocalFrame(config['origin_lat_deg'], config['origin_lon_deg'])


def check_schedulable(config, flow):
    """Raise ValueError when ``config`` schedules the flow model and ``flow`` (a flow
    supervisor) does not run the GPC (a FlowController) whose design could follow it, or
    adapts the model too (each would replace the other's)."""
    if config['schedule'] != 'fixed' and not isinstance(flow.controller, FlowController):
        raise ValueError(f'schedule {config["schedule"]} needs the flow GPC as the flow law, '
                         f'not {type(flow.controller).__name__}')
    if config['schedule'] != 'fixed' and config['adaptation']:
        raise ValueError(f'schedule {config["schedule"]} and adaptation both set the flow '
                         f'GPC\'s model: use one of them')
    if config['feedforward'] and (config['schedule'] != 'fixed' or config['adaptation']):
        raise ValueError(f'feedforward with schedule {config["schedule"]} or adaptation: the '
                         f'feedforward\'s GPC sees one plant at every operating point (the '
                         f'valve map carries the valve\'s gain); use schedule fixed and no '
                         f'adaptation')


def position_rules(config):
    """The :class:`SignalRules` of the valve position reading (0 closed to 1 open)."""
    return SignalRules('valve position', '1', lo=0.0, hi=1.0,
                       max_skew_s=config['max_stamp_skew_s'],
                       timeout_s=config['speed_timeout_s'])


def feedforward_flow(config, start_ns=0):
    """The :class:`FlowSupervisor` of a rate-loop parameter dict with ``feedforward`` on:
    the flow GPC as the correction of the valve map's feedforward."""
    controller = FeedforwardFlowController(flow_config(config), ValveMap.from_config(config),
                                           config['valve_full_travel_s'],
                                           config['preview_meter_lag_s'],
                                           dead_band_pct=config['valve_dead_band_pct'])
    return FlowSupervisor(flow_config(config), start_ns, controller=controller)


def nozzle_clock(config, flow_config_):
    """The :class:`NozzleClock` of a rate-loop parameter dict and its flow law's."""
    return NozzleClock(config['preview_meter_lag_s'], flow_config_['model_delay'],
                       flow_config_['sample_time_s'])


def open_width_rates(prescription, layout, centres, headings_rad, states):
    """The rate [l/ha] one regulating valve must lay across the open width of a boom of
    ``layout`` at each of ``centres`` (shape (m, 2) [m]) with ``headings_rad`` (one or shape
    (m,)) and the section ``states`` of each (a list of m): the map's rates under the open
    nozzles averaged by width, so that the valve's flow lays the volume the prescription
    asks of that width (docs/rate.md). Shape (m,)."""
    weights = np.array([layout.nozzle_states(s) for s in states], dtype=float)
    return prescription.rates_across(centres, headings_rad, layout.nozzle_offsets_m(),
                                     weights)


@dataclass(slots=True)
class RateStep:
    """One control instant of the rate loop.

    t_ns: the instant [ns]; target: the :class:`~sprayer_control.rate.controller.RateTarget`;
    record: the flow loop's :class:`~sprayer_control.common.health.StepRecord` (duty in
    ``record.step.duty_pct``); speed_source: 'primary', 'fallback', 'simulated' or None;
    states: the section states used; preview: True when setpoints ahead were given.
    """

    t_ns: int
    target: object
    record: object
    speed_source: str
    states: tuple
    preview: bool

    @property
    def duty_pct(self):
        """The valve duty applied [%]."""
        return self.record.step.duty_pct


class RateSupervisor(Reconfigurable):
    """The rate loop around a flow supervisor.

    config: values by :data:`RATE_LOOP_PARAMS` name; start_ns: when the loop starts [ns];
    flow: the :class:`FlowSupervisor` to drive (by default one built from ``config``: the
    GPC); prescription: a :class:`~sprayer_control.rate.prescription.PrescriptionMap`
    (None: the target rate is the parameter or the last rate/target); plan: what is known
    ahead, an object with ``speeds_kmh(times_s)`` and ``sections(times_s)``, each returning
    None when unknown (None: nothing is).

    With ``schedule`` open_width the flow GPC's design follows the open width of the section
    states it controls with (:class:`~sprayer_control.flow.schedule.DesignSchedule`, every
    width prepared here and at :meth:`prepare`); it needs the GPC (a FlowController) as the
    flow law.
    """

    def __init__(self, config=None, start_ns=0, flow=None, prescription=None, plan=None):
        config = merged(RATE_LOOP_PARAMS, dict(config or {}))
        if flow is None:
            flow = (feedforward_flow(config, start_ns) if config['feedforward'] else
                    FlowSupervisor(flow_config(config), start_ns))
        self.flow = flow
        self.rate = RateController(config)
        self._config = config
        count = self.rate.layout.count
        check_schedulable(config, self.flow)
        # With the feedforward the GPC sees one plant at every operating point (the map
        # carries the valve's gain): no schedule.
        self.feedforward = isinstance(self.flow.controller, FeedforwardFlowController)
        self.schedule = (DesignSchedule.from_config(config, self.flow.controller.parts,
                                                    self.rate.layout.sections)
                         if config['schedule'] != 'fixed' else None)
        self.position = Conditioner(position_rules(config))
        #: The section commands received, at their stamps: [(stamp_ns, states)], each a
        #: change of the states before it, back to a latency and a period before the last
        #: instant (:meth:`_book_commands`); the states before the first (None: the first's);
        #: the stamp of the last command received [ns] (None: none yet) and the last instant.
        self._commanded = deque()
        self._before = None
        self._told_ns = None
        self._booked_ns = None
        #: The open nozzles the flow law's design is for (operating-point schedule: the
        #: index of its design; None: the nominal design).
        self.scheduled_nozzles = None
        self.speed = Conditioner(speed_rules(config))
        self.fallback = Conditioner(speed_rules(config, 'fallback ground speed'))
        self.sections = Conditioner(sections_rules(config, count), maxlen=SECTION_MESSAGES)
        self.pressure = Conditioner(pressure_rules(config))
        self.rates = Conditioner(RATE_RULES)
        self.poses = Conditioner(pose_rules(config))
        #: The field's local frame (None: files and poses in local metres).
        self.frame = field_frame(config)
        #: The GNSS pose source (None: the pose is vehicle/odom's).
        self.gnss = GnssPose(self.frame, config) if config['pose_source'] == 'gnss' else None
        if prescription is None and config['prescription_file']:
            prescription = read_prescription(config['prescription_file'], frame=self.frame,
                                             default_rate_lha=config['target_rate_lha'])
        self.prescription = prescription
        self.plan = plan
        self.states = (True,) * count
        self.target_rate_lha = config['target_rate_lha']
        #: The pose in use (None: stale or none yet).
        self.pose = None
        #: Did the fallback speed agree with the primary the last time both were known
        #: (None: never compared)? And the two speeds then [km/h].
        self.fallback_agrees = None
        self.speeds_compared = None
        self._was_off = True
        self._resume_until_ns = 0
        self.last = None
        self._start_ns = self._health_ns = int(start_ns)
        self._window = {}
        self.window_s = 0.0
        #: The operator's console: counters, rate bump, manual mode, blocked nozzles.
        self.console = Console(config, self.rate, self.flow.measurement.rules.timeout_s)
        #: The needs past, for the setpoints ahead on the nozzles' clock.
        self.clock = nozzle_clock(config, self.flow.config)

    @property
    def controller(self):
        """The flow law the flow supervisor steps."""
        return self.flow.controller

    @property
    def config(self):
        """The parameter values in use (the flow law's as the flow supervisor has them)."""
        c = dict(self._config)
        c.update(flow_config(self.flow.config))
        return c

    @staticmethod
    def prepare(config):
        """Validate ``config``: (the merged config, the flow supervisor's parts, the design
        schedule or None)."""
        config = merged(RATE_LOOP_PARAMS, dict(config))
        rate = RateController(config)
        flow_parts = FlowSupervisor.prepare(flow_config(config))
        return (config, flow_parts,
                DesignSchedule.from_config(config, flow_parts.controller,
                                           rate.layout.sections))

    def apply(self, parts):
        """Switch to prepared parts from the next instant."""
        config, flow_parts, schedule = parts
        if tuple(config['section_nozzles']) != tuple(self._config['section_nozzles']):
            raise ValueError('section_nozzles is set at start-up only')
        check_schedulable(config, self.flow)
        self.flow.apply(flow_parts)
        self.schedule, self.scheduled_nozzles = schedule, None
        self._follow_open_width(self.states)
        self.rate = RateController(config)
        self._config = config
        self.console.configure(config, self.rate, self.flow.measurement.rules.timeout_s)
        clock = nozzle_clock(config, self.flow.config)
        clock._past.extend(self.clock._past)
        self.clock = clock
        self.speed.reconfigure(speed_rules(config))
        self.fallback.reconfigure(speed_rules(config, 'fallback ground speed'))
        self.sections.reconfigure(sections_rules(config, self.rate.layout.count))
        self.pressure.reconfigure(pressure_rules(config))
        self.poses.reconfigure(pose_rules(config))
        if self.gnss is not None:
            self.gnss.reconfigure(config)
        if self.rates.accepted == 0:
            self.target_rate_lha = config['target_rate_lha']

    def release(self):
        """Stop commanding (the valve holds)."""
        self.flow.release()

    # Inputs: each returns None when the reading is kept, else the reason it was refused.

    def on_speed(self, now_ns, stamp_ns, speed_m_s, fallback=False, frame_id=None):
        """A ground speed [m/s] from the primary (or the ``fallback``) source, forward in
        ``frame_id`` (None: the vehicle's frame, for ROS-free callers)."""
        frame_id = self._config['vehicle_frame_id'] if frame_id is None else frame_id
        conditioner = self.fallback if fallback else self.speed
        return conditioner.offer(now_ns, stamp_ns, speed_m_s, frame_id)

    def on_sections(self, now_ns, stamp_ns, states):
        """Section states, one bool per section, left to right (another count is
        'wrong_length')."""
        return self.sections.offer(now_ns, stamp_ns, tuple(bool(s) for s in states))

    def on_pressure(self, now_ns, stamp_ns, pressure_bar):
        """A boom pressure reading [bar]."""
        return self.pressure.offer(now_ns, stamp_ns, pressure_bar)

    def on_flow(self, now_ns, stamp_ns, flow_lpm):
        """A flowmeter reading [l/min] (the flow supervisor conditions it)."""
        return self.flow.on_measurement(now_ns, stamp_ns, flow_lpm)

    def on_target_rate(self, now_ns, rate_lha_):
        """A new target rate [l/ha] (used where no prescription map gives one)."""
        reason = self.rates.offer(now_ns, now_ns, rate_lha_)
        if reason is None:
            self.target_rate_lha = float(rate_lha_)
        return reason

    def on_pose(self, now_ns, stamp_ns, x_m, y_m, heading_rad, frame_id=None,
                child_frame_id=None):
        """The vehicle's position in the map frame [m] and heading [rad, from x, counter-
        clockwise] stamped ``stamp_ns``, for the prescription map; ``frame_id`` /
        ``child_frame_id``: the frames it is given in and of (None: the map's and the
        vehicle's, for ROS-free callers). Used, as every input, from the first instant after
        its stamp. Returns None when kept, else the reason."""
        c = self._config
        source = (c['map_frame_id'] if frame_id is None else frame_id,
                  c['vehicle_frame_id'] if child_frame_id is None else child_frame_id)
        return self.poses.offer(now_ns, stamp_ns, (float(x_m), float(y_m), float(heading_rad)),
                                source)

    def on_fix(self, now_ns, stamp_ns, status, lat_deg, lon_deg, covariance=None,
               covariance_type=0):
        """A GNSS fix (pose_source gnss; :meth:`GnssPose.on_fix`): with a heading, the boom
        pose it gives is offered as :meth:`on_pose`. Returns None when kept, else the
        reason (the fix's or the pose's)."""
        if self.gnss is None:
            raise ValueError('a GNSS fix needs pose_source gnss')
        reason, pose = self.gnss.on_fix(now_ns, stamp_ns, status, lat_deg, lon_deg,
                                        covariance, covariance_type)
        if reason is None and pose is not None:
            return self.on_pose(now_ns, stamp_ns, *pose)
        return reason

    def on_heading(self, now_ns, stamp_ns, true_heading_rad):
        """A dual-antenna heading [rad from true north, clockwise] (pose_source gnss)."""
        return self.gnss.on_heading(now_ns, stamp_ns, true_heading_rad)

    def on_gnss_velocity(self, now_ns, stamp_ns, east_m_s, north_m_s):
        """The receiver's velocity [m/s] east and north: the course over ground."""
        return self.gnss.on_velocity(now_ns, stamp_ns, east_m_s, north_m_s)

    def pose_lost(self, t_ns):
        """True when the loop has run past one pose timeout and has no pose now (a GNSS fix
        lost, refused or without a heading; the odometry stale): the sections hold."""
        return (self.poses.latest(t_ns) is None and
                t_ns - self._start_ns > self._config['pose_timeout_s'] * 1e9)

    def _follow_open_width(self, states):
        """Give the flow law the design of the open width of ``states`` when it changed
        (bumpless: :meth:`~sprayer_control.flow.gpc.GpcController.configure`); with no
        section open the valve holds and the design stays."""
        if self.schedule is None or isinstance(self.schedule, OperatingPointSchedule):
            return
        nozzles = self.rate.layout.open_nozzles(states)
        if nozzles and nozzles != self.scheduled_nozzles:
            self.flow.controller.apply(self.schedule.parts(nozzles))
            self.scheduled_nozzles = nozzles

    def _follow_operating_point(self, target):
        """With the operating-point schedule, give the flow law the design nearest the
        model gain at ``target``'s flow per open nozzle and open width (bumpless); with
        regulation off the design stays."""
        if not isinstance(self.schedule, OperatingPointSchedule) or target.flow_lpm is None:
            return
        gain = self.schedule.gain(target.flow_lpm / target.nozzles, target.nozzles)
        index = self.schedule.index(gain)
        if index != self.scheduled_nozzles:
            self.flow.controller.apply(self.schedule.parts(index))
            self.scheduled_nozzles = index

    # The control instant.

    def _speeds_kmh(self, t_ns):
        """(primary, fallback) speeds at ``t_ns`` [km/h], negative reversing; None when
        stale."""
        c = self._config
        primary = self.speed.latest(t_ns)
        fallback = self.fallback.latest(t_ns) if c['fallback_speed'] else None
        return (None if primary is None else primary.value * c['speed_scale'] * KMH_PER_MS,
                None if fallback is None else
                fallback.value * c['fallback_speed_scale'] * KMH_PER_MS)

    def _cross_check(self, t_ns):
        """Compare the two speed sources while both are known (:attr:`fallback_agrees`)."""
        c = self._config
        primary, fallback = self._speeds_kmh(t_ns)
        if primary is None or fallback is None or c['speed_source'] == 'simulated':
            return
        tolerance = max(c['fallback_tolerance_kmh'],
                        c['fallback_tolerance_pct'] / 100.0 * abs(primary))
        self.fallback_agrees = abs(primary - fallback) <= tolerance
        self.speeds_compared = (primary, fallback)

    def speed_now(self, t_ns):
        """(speed [km/h, negative reversing] or None, source) at ``t_ns``: the primary, else
        the fallback unless it disagreed with the primary the last time both were known."""
        c = self._config
        if c['speed_source'] == 'simulated':
            return c['simulated_speed_kmh'], 'simulated'
        primary, fallback = self._speeds_kmh(t_ns)
        if primary is not None:
            return primary, 'primary'
        if fallback is not None and self.fallback_agrees is not False:
            return fallback, 'fallback'
        return None, None

    def rates_under(self, centres, heading_rad, states):
        """:func:`open_width_rates` of this loop's map and boom."""
        return open_width_rates(self.prescription, self.rate.layout, centres, heading_rad,
                                states)

    def rate_now(self):
        """The target rate [l/ha] here: the map's under the open width at the pose
        (:meth:`rates_under`), else (no map, or the pose is stale) the target rate."""
        if self.prescription is not None and self.pose is not None:
            x, y, heading = self.pose
            return float(self.rates_under([(x, y)], heading, [self.states])[0])
        return self.target_rate_lha

    def future(self, t_ns, speed_kmh, rate):
        """The setpoints ahead [l/min] over the GPC's N2 when anything ahead is known, else
        None (then the flow law sees a constant reference): the readings the flowmeter will
        show when the nozzles pass the needs ahead (:class:`NozzleClock`)."""
        ahead = self.needs_ahead(t_ns, speed_kmh, rate, self.flow.config['n2'])
        return None if ahead is None else self.clock.readings(ahead[0])

    def needs_ahead(self, t_ns, speed_kmh, rate, n, latency_s=0.0, lead=False):
        """(the flows the nozzles need at the next ``n`` instants [l/min], shape (n,), the
        section states then) when anything ahead is known and preview is on, else None;
        ``latency_s``: the states are those commanded that long before each instant (the
        section valves' own, for the flows the valve must deliver); ``lead``: the instants
        before the first that sprays take its flow (:meth:`RateController.future_flows`)."""
        if not self._config['preview'] or speed_kmh is None:
            return None
        ts = self.flow.config['sample_time_s']
        times = t_ns * 1e-9 + ts * np.arange(1, n + 1)
        speeds = states = rates = None
        if self.plan is not None:
            speeds = self.plan.speeds_kmh(times)
            # The section valves switch ``latency_s`` after the command, which goes out at
            # the first control instant at or after the planned switch: the section
            # control's own (a plan of ``command_instants``), else this loop's.
            commanded = times - self.command_lead_s(latency_s)
            if latency_s > 0.0 and not getattr(self.plan, 'command_instants', False):
                commanded = np.floor(commanded / ts + 1e-6) * ts
            states = self.plan.sections(commanded)
            if states is not None and latency_s > 0.0:
                # Commands this loop has received (and those before the plan was made): the
                # states commanded then. A command issued since (this instant's, which
                # reaches the loop at the next) is the plan's to tell.
                told_s = -math.inf if self._told_ns is None else self._told_ns * 1e-9
                since_s = max(told_s + 1e-6, getattr(self.plan, 't0_s', -math.inf) - 1e-6)
                states = [self.commanded_at(int(round(c * 1e9))) if c < since_s else s
                          for c, s in zip(commanded, states)]
        planned = speeds is not None or states is not None
        speeds = np.full(n, speed_kmh) if speeds is None else np.asarray(speeds, dtype=float)
        if states is None:
            # Nothing planned: the commands stay as they are, and those already issued take
            # effect a latency after they went out.
            states = self.in_force(t_ns, range(1, n + 1), latency_s)
        if self.prescription is not None and self.pose is not None:
            # Ahead on the path: the heading held, at the planned (else the present) speeds.
            x, y, heading = self.pose
            dist = np.cumsum(speeds / KMH_PER_MS * ts)
            rates = self.console.bumped(self.rates_under(
                np.column_stack((x + dist * math.cos(heading), y + dist * math.sin(heading))),
                heading, states))
        elif not planned:
            return None
        rates = [rate] * n if rates is None else list(rates)
        flows = self.rate.future_flows(rates, speeds, states, lead)
        return None if flows is None else (flows, states)

    def command_lead_s(self, latency_s):
        """How long [s] before one of this loop's instants the commands in force then went
        out at the latest, the valves switching ``latency_s`` [s] after their command: a
        switch between two instants counts at the nearer one (midway, at the later; one on
        an instant, at that one), the flow the valve is set for changing only at an
        instant. Without latency, the command of the instant itself."""
        return latency_s - (0.5 * self.flow.config['sample_time_s'] - 1e-6
                            if latency_s > 0.0 else 0.0)

    def in_force(self, t_ns, ahead, latency_s):
        """The section states in force at the instants ``ahead`` (counts of this loop's
        period after this instant ``t_ns`` [ns], 0 for this one; :meth:`command_lead_s`),
        those commanded by now (:meth:`commanded_at`); one not commanded yet is taken as
        the present one (:attr:`states`)."""
        step_ns = int(round(self.flow.config['sample_time_s'] * 1e9))
        lead_ns = int(round(self.command_lead_s(latency_s) * 1e9))
        then = [t_ns + j * step_ns - lead_ns for j in ahead]
        return [self.commanded_at(c) if c <= t_ns else self.states for c in then]

    def commanded_at(self, t_ns):
        """The section states commanded at ``t_ns`` [ns] (the last ones stamped at or before
        it; before those kept, the last one forgotten, or the first received)."""
        for stamp, states in reversed(self._commanded):
            if stamp <= t_ns:
                return states
        if self._before is not None:
            return self._before
        return self._commanded[0][1] if self._commanded else self.states

    def _book_commands(self, t_ns):
        """Book the section commands received since the last instant ``t_ns`` [ns], each at
        its own stamp (a section control stepping faster than this loop switches between
        its instants; one received late, stamped before the last instant, is booked at its
        stamp too), and forget those older than any instant asks for (a latency and a
        period before this one)."""
        c = self._commanded
        if self._booked_ns is not None and t_ns < self._booked_ns:
            # The clock went back: the commands booked are of the old time line.
            c.clear()
            self._before, self._told_ns = self.states, None
        self._booked_ns = t_ns
        # From the last stamp received on, inclusive: a message republished at that stamp
        # replaces it, as in the conditioner.
        after = -math.inf if self._told_ns is None else self._told_ns - 1
        for sample in self.sections.between(after, t_ns):
            stamp = int(sample.stamp_ns)
            if c and c[-1][0] == stamp:
                c.pop()
            before = c[-1][1] if c else self._before
            if sample.value != before:
                c.append((stamp, sample.value))
            self._told_ns = stamp
        keep = t_ns - int(round((self._config['section_latency_s'] +
                                 self.flow.config['sample_time_s']) * 1e9))
        while len(c) > 1 and c[1][0] <= keep:
            self._before = c.popleft()[1]

    def on_position(self, now_ns, stamp_ns, angle_rad):
        """A valve position reading, the plunger angle [rad] (0 to ``valve_travel_rad``),
        for the feedforward; None when kept, else the reason it was refused."""
        return self.position.offer(now_ns, stamp_ns,
                                   float(angle_rad) / self._config['valve_travel_rad'])

    def _feedforward_context(self, t_ns, speed_kmh, rate, target):
        """Hand the feedforward the needs and open nozzles at the next instants and the
        valve position (the sensor's when configured and fresh, else its estimate)."""
        c = self._config
        ts = self.flow.config['sample_time_s']
        n = max(self.flow.config['n2'],
                int(math.ceil(0.5 * c['valve_full_travel_s'] / ts)) + 2)
        # With every section closed (nothing to regulate) the needs ahead still set the
        # valve for the sections that open next.
        closed = target.off == 'sections'
        ahead = None if target.flow_lpm is None and not closed else self.needs_ahead(
            t_ns, speed_kmh, rate, n, c['section_latency_s'], lead=closed)
        layout = self.rate.layout
        if ahead is None:
            needs = np.full(n, target.flow_lpm if target.flow_lpm is not None else 0.0)
            if closed:
                # Commanded closed, the valves still open for their latency: they close a
                # latency after the command, not never.
                states = self.in_force(t_ns, range(1, n + 1), c['section_latency_s'])
            else:
                states = self.in_force(t_ns, [0], c['section_latency_s']) * n
            nozzles = np.array([layout.open_nozzles(s) for s in states])
        else:
            needs = ahead[0]
            nozzles = np.array([layout.open_nozzles(s) for s in ahead[1]])
        reading = None
        if c['valve_position_source'] == 'sensor':
            sample = self.position.latest(t_ns)
            if sample is not None:
                # The reading of the instant before, moved on by the duty held since.
                reading = self.flow.controller.feedforward.advance(
                    sample.value, self.flow.controller.duty_pct)
        self.flow.controller.set_context(needs, nozzles, reading,
                                         self.nozzles_over(t_ns, ts, c['section_latency_s']))

    def nozzles_over(self, t_ns, ts_s, latency_s):
        """The open nozzles over the interval from ``t_ns`` [ns] to ``ts_s`` [s] later, the
        valves switching ``latency_s`` [s] after each command received: ``[(0.0, n0), (f1,
        n1), ...]``, from the fraction f of the interval on n open (a section control
        stepping faster than this loop switches between its instants)."""
        lat_ns, ts_ns = int(round(latency_s * 1e9)), int(round(ts_s * 1e9))
        layout = self.rate.layout
        pieces = [(0.0, layout.open_nozzles(self.commanded_at(t_ns - lat_ns)))]
        for stamp, states in self._commanded:
            f = (stamp + lat_ns - t_ns) / ts_ns
            if 0.0 < f < 1.0:
                n = layout.open_nozzles(states)
                if n != pieces[-1][1]:
                    pieces.append((f, n))
        return pieces

    def control(self, t_ns):
        """One control instant at ``t_ns`` [ns]; returns the :class:`RateStep`."""
        pose = self.poses.latest(t_ns)
        self.pose = None if pose is None else pose.value
        sample = self.sections.latest(t_ns)
        if sample is not None:
            if sample.value != self.states:
                self._window['section_changes'] = self._window.get('section_changes', 0) + 1
            self.states = sample.value
        self._follow_open_width(self.states)
        self._cross_check(t_ns)
        speed_kmh, source = self.speed_now(t_ns)
        pressure = self.pressure.latest(t_ns)
        flow = self.flow.last.step.flow_lpm if self.flow.last is not None else None
        rate = self.console.bumped(self.rate_now())
        target = self.rate.target(rate, speed_kmh, self.states,
                                  pressure.value if pressure is not None else None, flow)
        self._follow_operating_point(target)
        self.clock.push(target.flow_lpm)
        # Stamped when they were commanded: the valves switch a latency after that, not
        # after the instant the command reached this loop.
        self._book_commands(t_ns)
        future = None if target.flow_lpm is None else self.future(t_ns, speed_kmh, rate)
        if self.feedforward:
            self._feedforward_context(t_ns, speed_kmh, rate, target)
        setpoint = target.flow_lpm
        if setpoint is not None and self._was_off and not self.feedforward:
            # The feedforward's deviation waits for the meter itself: no hold.
            self._resume_until_ns = t_ns + int(self._config['resume_hold_s'] * 1e9)
        self._was_off = setpoint is None
        if t_ns < self._resume_until_ns:
            setpoint = future = None
            self._window['resume_hold'] = self._window.get('resume_hold', 0) + 1
        pressure = pressure.value if pressure is not None else None
        manual = self.console.manual_duty(t_ns, pressure)
        if manual is not None:
            # The operator's: the flow law holds and tracks the flow, the duty is theirs.
            setpoint = future = None
        self.flow.command_setpoint(setpoint)
        record = self.flow.control(t_ns, future)
        if manual is not None:
            record = replace(record, step=replace(record.step, duty_pct=manual))
        step = RateStep(t_ns, target, record, source, self.states, future is not None)
        self._count(step)
        self.console.observe(step, pressure, manual)
        self.last = step
        return step

    def _count(self, step):
        w, t = self._window, step.target
        w['steps'] = w.get('steps', 0) + 1
        off = t.off
        if off == 'no_speed' and not self.speed_lost(step.t_ns):
            off = 'speed_not_yet'
        disagree = (self.fallback_agrees is False and step.speed_source in ('primary', None)
                    and 'speed_disagree')
        for key in (off and f'off_{off}', t.window, t.limit and f'limit_{t.limit}',
                    step.speed_source and f'speed_{step.speed_source}', disagree):
            if key:
                w[key] = w.get(key, 0) + 1
        if t.window is not None:
            self.window_s += self.flow.config['sample_time_s']
            w['message'] = self.rate.window_message(t)

    def _model_gain(self):
        """The gain of the flow law's design model relative to model_b."""
        if self.schedule is None or self.scheduled_nozzles is None:
            return 1.0
        if isinstance(self.schedule, OperatingPointSchedule):
            return self.schedule.grid[self.scheduled_nozzles]
        return self.schedule.gain(self.scheduled_nozzles)

    def speed_lost(self, t_ns):
        """True when no speed is known and the loop has run past one speed timeout."""
        return (self.speed_now(t_ns)[0] is None and
                t_ns - self._start_ns > self._config['speed_timeout_s'] * 1e9)

    def health(self, t_ns):
        """The verdict on the instants since the last call (which starts a new window)."""
        flow = self.flow.health(t_ns)
        w, self._window = self._window, {}
        window_s, self._health_ns = (t_ns - self._health_ns) * 1e-9, t_ns
        c, last = self._config, self.last
        level, message = flow.level, flow.message
        regulation_off = sum(w.get(k, 0) for k in ('off_speed', 'off_sections', 'off_reversing'))
        if message == NO_SETPOINT_MESSAGE:
            # The rate layer holds the valve on purpose (regulation off, resuming): it says
            # why below.
            level, message = OK, 'controlling'
        pose_stale = ((self.prescription is not None or self.gnss is not None) and
                      self.pose is None and t_ns - self._start_ns > c['pose_timeout_s'] * 1e9)
        changes = w.get('section_changes', 0)
        if w.get('off_no_speed'):
            level, message = ERROR, 'ground speed lost: valve held'
            if self.fallback_agrees is False and c['fallback_speed']:
                message += ' (the fallback speed disagreed with the primary)'
        elif level == ERROR:
            pass
        elif pose_stale and self.gnss is not None:
            level = WARN
            message = f'GNSS fix lost ({self.gnss.lost_reason(t_ns)}): sections hold'
            if self.prescription is not None:
                message += (f', the map\'s rate is not used, applying '
                            f'{self.target_rate_lha:g} l/ha')
        elif pose_stale:
            level = WARN
            message = (f'vehicle pose stale: the map\'s rate is not used, applying '
                       f'{self.target_rate_lha:g} l/ha')
        elif w.get('resume_hold') and changes >= 2:
            level = WARN
            message = (f'sections flapping: {changes} changes in {window_s:.1f} s, the valve '
                       f'holds {c["resume_hold_s"]:g} s at each restart')
        elif w.get('message'):
            level, message = WARN, w['message']
        elif w.get('limit_gate'):
            level = WARN
            message = (f'pressure gate: setpoint capped to keep the boom at or below '
                       f'{c["line_max_pressure_bar"]:g} bar')
        elif self.sections.accepted and self.sections.latest(t_ns) is None:
            level, message = WARN, 'section states stale: keeping the last ones'
        elif w.get('off_reversing'):
            level, message = WARN, 'reversing: valve held'
        elif regulation_off and regulation_off == w.get('steps'):
            level = OK
            message = ('all sections off: valve held' if w.get('off_sections') else
                       f'regulation off below {c["regulation_min_speed_kmh"]:g} km/h: valve '
                       f'held')
        elif w.get('speed_fallback'):
            level = max(level, WARN)
            message = 'primary ground speed stale: using the fallback speed'
        elif w.get('speed_disagree'):
            level = max(level, WARN)
            primary, fallback = self.speeds_compared
            message = (f'ground speed sources disagree: primary {primary:.1f} km/h, fallback '
                       f'{fallback:.1f} km/h')
        elif level == OK and w.get('resume_hold'):
            message = (f'regulation resuming: valve held {c["resume_hold_s"]:g} s while the '
                       f'flowmeter catches up')
        elif level == OK and regulation_off:
            message = 'regulation off on some steps: valve held on them'
        elif level == OK and last is not None:
            t = last.target
            message = (f'applying {t.rate_lha:g} l/ha at {t.speed_kmh:.1f} km/h over '
                       f'{t.width_m:g} m')
        values = dict(flow.values)
        t = last.target if last is not None else None
        measured = last.record.step.flow_lpm if last is not None else None
        applied = (rate_lha(measured, t.speed_kmh, t.width_m)
                   if t is not None and measured is not None and t.speed_kmh == t.speed_kmh
                   else None)
        values.update({
            'target_rate_lha': t.rate_lha if t else math.nan,
            'applied_rate_lha': math.nan if applied is None else applied,
            'speed_kmh': t.speed_kmh if t else math.nan,
            'speed_source': last.speed_source if last else 'none',
            'width_m': t.width_m if t else math.nan,
            'open_sections': ''.join('1' if s else '0' for s in self.states),
            'nozzle_window_kmh': ('%.1f-%.1f' % safe_speed_window_kmh(*t.speed_window_kmh)
                                  if t is not None and t.speed_window_kmh else '-'),
            'outside_window_s': self.window_s,
            'model_gain': self._model_gain(),
            'preview': bool(last.preview) if last else False,
            'section_changes': changes,
            'resume_hold_steps': w.get('resume_hold', 0),
            'speed_sources_agree': ('unknown' if self.fallback_agrees is None else
                                    str(self.fallback_agrees).lower()),
            'pose_stale': pose_stale,
        })
        values.update(self.speed.counts('rejected_speed_'))
        values.update(self.fallback.counts('rejected_fallback_speed_'))
        values.update(self.sections.counts('rejected_sections_'))
        values.update(self.pressure.counts('rejected_pressure_'))
        values.update(self.poses.counts('rejected_pose_'))
        values.update(self.rates.counts('rejected_rate_target_'))
        if self.gnss is not None:
            values['gnss_status'] = 'none' if self.gnss.status is None else self.gnss.status
            values.update(self.gnss.fixes.counts('rejected_gnss_fix_'))
            values.update(self.gnss.headings.counts('rejected_gnss_heading_'))
        return self.console.report(Health(level, message, values))
