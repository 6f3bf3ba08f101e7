"""Declare :class:`~sprayer_control.common.params.ParamSpec` lists as ROS 2 parameters.

The validation pattern of rclpy's parameter callbacks: ``on_set`` validates the whole
candidate configuration (current values overlaid with the change) and builds what it
would need, without side effects; ``post_set`` applies what ``on_set`` prepared.
"""

import math

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rcl_interfaces.msg import ParameterValue, SetParametersResult
from rclpy.parameter import Parameter

from sprayer_control.common.params import DIAGNOSTICS_PERIOD, FRAME_PREFIX, node_params, \
    with_frame_prefix

_TYPES = {
    'double': Parameter.Type.DOUBLE, 'integer': Parameter.Type.INTEGER,
    'bool': Parameter.Type.BOOL, 'string': Parameter.Type.STRING,
    'double_array': Parameter.Type.DOUBLE_ARRAY, 'string_array': Parameter.Type.STRING_ARRAY,
}


def _descriptor(spec):
    desc = ParameterDescriptor(description=spec.description, read_only=spec.read_only)
    if spec.choices:
        desc.additional_constraints = 'one of: ' + ', '.join(spec.choices)
    lo, hi = spec.lo, spec.hi
    if spec.kind == 'double' and lo is not None and hi is not None and \
            math.isfinite(lo) and math.isfinite(hi):
        desc.floating_point_range = [FloatingPointRange(from_value=float(lo),
                                                        to_value=float(hi), step=0.0)]
    elif spec.kind == 'integer' and lo is not None and hi is not None:
        desc.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=1)]
    return desc


def _value(spec, value):
    """A ROS-side value as the core expects it (arrays become tuples)."""
    if spec.kind.endswith('_array'):
        return tuple(value)
    return value


def _declare_empty_array(node, name, ptype, desc):
    """Declare an array parameter whose default is empty; return the parameter.

    rclpy infers no type from ``[]`` and, declared by type alone, leaves it unset: its
    GetParameters and DescribeParameters services then answer a request naming it (what
    ``ros2 param dump`` sends for every name) with nothing at all. Without an override it
    is declared untyped and given the typed empty value with ``desc`` in one
    ``set_descriptor``; an override is declared by type, so a wrong type is refused.
    (The private ``_parameter_overrides`` is the only place rclpy keeps them.)
    """
    override = node._parameter_overrides.get(name)
    # A file's `name: []` (what a dump writes) is an override of no type: the default.
    if override is not None and override.type_ != Parameter.Type.NOT_SET:
        return node.declare_parameter(name, ptype, desc)
    node.declare_parameter(name, None, ParameterDescriptor(dynamic_typing=True))
    desc.type = ptype.value
    node.set_descriptor(name, desc, alternative_value=ParameterValue(type=ptype.value))
    return node.get_parameter(name)


def declare_specs(node, specs):
    """Declare every spec on ``node`` and the parameters every node has
    (:func:`~sprayer_control.common.params.node_params`: ``diagnostics_period_s``, and
    ``frame_prefix`` beside frame ids); return ``{name: value}`` of ``specs`` with overrides
    applied and the frame prefix put before each frame id."""
    values = {}
    for spec in node_params(specs):
        ptype = _TYPES[spec.kind]
        desc = _descriptor(spec)
        if spec.kind.endswith('_array') and not spec.default:
            value = _declare_empty_array(node, spec.name, ptype, desc).value
        else:
            default = list(spec.default) if spec.kind.endswith('_array') else spec.default
            value = node.declare_parameter(spec.name, default, desc).value
        values[spec.name] = _value(spec, value)
    unknown = undeclared_overrides(node)
    if unknown:
        node.get_logger().warning(
            f'unknown parameter(s) {unknown} ignored (a misspelling?); {node.get_name()} '
            f'declares: {", ".join(sorted(node._parameters))}')
    return with_frame_prefix({s.name: values[s.name] for s in specs}, frame_prefix(node))


def frame_prefix(node):
    """The node's ``frame_prefix`` ('' when it has no frame ids)."""
    return node.get_parameter(FRAME_PREFIX.name).value if node.has_parameter(
        FRAME_PREFIX.name) else ''


def diagnostics_period_s(node):
    """The node's ``diagnostics_period_s`` [s], declared by :func:`declare_specs`."""
    return node.get_parameter(DIAGNOSTICS_PERIOD.name).value


def undeclared_overrides(node):
    """The names given to ``node`` by -p or a parameter file that it did not declare
    (QoS overrides apart), sorted."""
    return sorted(name for name in node._parameter_overrides
                  if name not in node._parameters and not name.startswith('qos_overrides.'))


class ParamBinding:
    """Keeps a node's parameters and a core object consistent.

    ``prepare(config) -> parts`` must raise ValueError (the reason shown to the user) for an
    invalid configuration and build the parts otherwise; ``apply(parts)`` switches the
    running object to them. Only names in ``specs`` are handled; others pass through.
    """

    def __init__(self, node, specs, values, prepare, apply):
        self._node = node
        self._specs = {s.name: s for s in specs}
        self.values = dict(values)
        self._prepare = prepare
        self._apply = apply
        self._pending = None
        node.add_on_set_parameters_callback(self._on_set)
        node.add_post_set_parameters_callback(self._post_set)

    def _on_set(self, params):
        changes = with_frame_prefix({p.name: _value(self._specs[p.name], p.value)
                                     for p in params if p.name in self._specs},
                                    frame_prefix(self._node))
        if not changes:
            return SetParametersResult(successful=True)
        candidate = dict(self.values)
        candidate.update(changes)
        try:
            for name, value in changes.items():
                self._specs[name].check(value)
            parts = self._prepare(candidate)
        except (ValueError, TypeError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        self._pending = (candidate, parts)
        return SetParametersResult(successful=True)

    def _post_set(self, params):
        if self._pending is None or not any(p.name in self._specs for p in params):
            return
        candidate, parts = self._pending
        self._pending = None
        self._apply(parts)
        self.values = candidate
