"""Parameter specifications shared by the nodes, their YAML files and the README.

A :class:`ParamSpec` is plain data (no rclpy): the node declares it as a ROS parameter,
the docs table is generated from it, and the core's config classes read the same names.
"""

from dataclasses import dataclass
import math


@dataclass(frozen=True)
class ParamSpec:
    """One node parameter.

    name: ROS parameter name; default: value and type (float, int, bool, str, or a tuple
    of float / str for arrays); description: one line, with the unit; lo, hi: inclusive
    range for numbers (None: unbounded on that side); choices: allowed strings;
    read_only: set only at start-up.
    """

    name: str
    default: object
    description: str
    lo: float = None
    hi: float = None
    choices: tuple = ()
    read_only: bool = False
    array_of: type = float

    @property
    def kind(self):
        """'double', 'integer', 'bool', 'string', 'double_array' or 'string_array'."""
        d = self.default
        if isinstance(d, bool):
            return 'bool'
        if isinstance(d, int):
            return 'integer'
        if isinstance(d, float):
            return 'double'
        if isinstance(d, str):
            return 'string'
        if isinstance(d, tuple):
            return 'string_array' if self.array_of is str else 'double_array'
        raise TypeError(f'{self.name}: unsupported default {d!r}')

    def check(self, value):
        """Raise ValueError if ``value`` is of the wrong type or outside the range or
        choices (an int is a valid double, as ROS takes ``2`` for ``2.0`` in YAML)."""
        kind = self.kind
        number = isinstance(value, (int, float)) and not isinstance(value, bool)
        ok = {'double': number, 'integer': number and isinstance(value, int),
              'bool': isinstance(value, bool), 'string': isinstance(value, str)}.get(kind)
        if ok is None:                                       # arrays
            elem = str if kind == 'string_array' else (int, float)
            ok = isinstance(value, (list, tuple)) and all(
                isinstance(v, elem) and not isinstance(v, bool) for v in value)
        if not ok:
            what = kind.replace('_', ' ')
            raise ValueError(f'{self.name} must be {"an" if what[0] in "aeiou" else "a"} '
                             f'{what}, got {value!r} ({type(value).__name__})')
        if self.choices:
            values = value if isinstance(value, (list, tuple)) else [value]
            for v in values:
                if v not in self.choices:
                    raise ValueError(f'{self.name} must be one of {list(self.choices)}, got {v!r}')
        if self.kind in ('double', 'integer'):
            if isinstance(value, float) and math.isnan(value):
                raise ValueError(f'{self.name} is NaN')
            if self.lo is not None and value < self.lo:
                raise ValueError(f'{self.name} must be >= {self.lo}, got {value}')
            if self.hi is not None and value > self.hi:
                raise ValueError(f'{self.name} must be <= {self.hi}, got {value}')

    def range_text(self):
        """The range or choices as README text."""
        if self.choices:
            return ' / '.join(self.choices)
        if self.lo is None and self.hi is None:
            return ''
        lo = '-inf' if self.lo is None else f'{self.lo:g}'
        hi = 'inf' if self.hi is None else f'{self.hi:g}'
        return f'[{lo}, {hi}]'

    def default_text(self):
        """The default as README / YAML text."""
        return format_value(self.default)


def format_value(v):
    """A parameter value as YAML text (floats keep their point, inf is .inf)."""
    if isinstance(v, (tuple, list)):
        return '[' + ', '.join(format_value(x) for x in v) + ']'
    if isinstance(v, bool):
        return 'true' if v else 'false'
    if isinstance(v, float):
        if math.isinf(v):
            return '.inf' if v > 0 else '-.inf'
        return repr(v)
    if isinstance(v, str):
        return f"'{v}'"
    return str(v)


def from_file_value(spec, value):
    """A value read from a YAML parameter file in ``spec``'s type, as ROS reads it: lists
    become tuples, and numbers for doubles become floats (PyYAML reads ``1e-3`` as text and
    ``2`` as an integer; ROS takes both for doubles)."""
    def number(v):
        if isinstance(v, str):
            try:
                return float(v)
            except ValueError:
                return v
        if isinstance(v, int) and not isinstance(v, bool):
            return float(v)
        return v
    kind = spec.kind
    if isinstance(value, list):
        return tuple(number(v) for v in value) if kind == 'double_array' else tuple(value)
    return number(value) if kind == 'double' else value


def defaults(specs):
    """``{name: default}`` for a sequence of specs."""
    return {s.name: s.default for s in specs}


def merged(specs, values):
    """Defaults overlaid with ``values``; unknown names raise ValueError; every value is
    checked against its spec."""
    known = {s.name: s for s in specs}
    unknown = sorted(set(values) - set(known))
    if unknown:
        raise ValueError(f'unknown parameter(s) {unknown}; known: {sorted(known)}')
    out = defaults(specs)
    out.update(values)
    for name, value in out.items():
        known[name].check(value)
    return out


def markdown_table(specs):
    """A README table of the specs."""
    lines = ['| parameter | default | range | description |', '| --- | --- | --- | --- |']
    for s in specs:
        ro = ' (read-only)' if s.read_only else ''
        lines.append(f'| `{s.name}` | `{s.default_text()}` | {s.range_text()} | '
                     f'{s.description}{ro} |')
    return '\n'.join(lines)


#: Parameters every node of the package declares beside its own
#: (:func:`sprayer_control.ros.parameters.declare_specs` adds them).
DIAGNOSTICS_PERIOD = ParamSpec(
    'diagnostics_period_s', 1.0, 'Period of the node\'s status on /diagnostics [s], on its '
    'clock (simulated time under use_sim_time; sim_clock\'s is the steady clock).', lo=1e-3,
    hi=3600.0, read_only=True)
NODE_PARAMS = (DIAGNOSTICS_PERIOD,)
#: REP 105 with several robots in one graph: the prefix robot_state_publisher calls
#: ``frame_prefix``. Declared by every node with a frame id parameter (:func:`frame_names`).
FRAME_PREFIX = ParamSpec(
    'frame_prefix', '', 'Put before every frame id the node publishes or expects (each of its '
    '*frame_id(s) parameters), as robot_state_publisher\'s frame_prefix: left/ makes '
    'base_link left/base_link; empty: the frame ids as given.', read_only=True)


def frame_names(specs):
    """The names of the frame id parameters among ``specs`` (``*frame_id``, ``*frame_ids``)."""
    return tuple(s.name for s in specs if s.name.endswith(('frame_id', 'frame_ids')))


def node_params(specs):
    """Every parameter a node with ``specs`` declares: ``specs``, :data:`NODE_PARAMS` and,
    when it has frame ids, :data:`FRAME_PREFIX`."""
    return tuple(specs) + NODE_PARAMS + ((FRAME_PREFIX,) if frame_names(specs) else ())


def prefixed(prefix, frame_id):
    """``frame_id`` under ``frame_prefix`` ``prefix``: put before it, as robot_state_publisher
    does (``left/`` and ``base_link`` make ``left/base_link``)."""
    return prefix + frame_id


def with_frame_prefix(values, prefix):
    """``values`` ({name: value}) with each frame id (a string or a tuple of them) of the
    frame id parameters among them :func:`prefixed` by ``prefix``."""
    out = dict(values)
    for name in frame_names(ParamSpec(n, '', '') for n in values):
        value = values[name]
        out[name] = prefixed(prefix, value) if isinstance(value, str) else tuple(
            prefixed(prefix, f) for f in value)
    return out


#: Parameters every controller node has beside its controller's (see
#: :mod:`sprayer_control.ros.controller_node`).
LIFECYCLE_PARAMS = (
    ParamSpec('autostart', True, 'Configure and activate at start-up; false: wait for the '
              'lifecycle transitions (ros2 lifecycle set <node> configure, activate).',
              read_only=True),
)


class Reconfigurable:
    """``reconfigure(changes)`` for a class with ``config`` (the parameter values in use),
    ``prepare(config)`` (validate, build; ValueError with the reason) and ``apply(parts)``
    (switch to what prepare built)."""

    def reconfigure(self, changes):
        """Validate and apply a dict of parameter changes in one go."""
        config = dict(self.config)
        config.update(changes)
        self.apply(self.prepare(config))
