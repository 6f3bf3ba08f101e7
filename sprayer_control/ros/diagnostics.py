"""``diagnostic_msgs`` for ``/diagnostics`` from a ROS-free
:class:`~sprayer_control.common.health.Health`."""

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

OK = DiagnosticStatus.OK
WARN = DiagnosticStatus.WARN
ERROR = DiagnosticStatus.ERROR
STALE = DiagnosticStatus.STALE


def status(name, hardware_id, health):
    """A DiagnosticStatus of ``health``; its values are turned into strings."""
    return DiagnosticStatus(
        level=bytes([health.level]), name=name, message=health.message,
        hardware_id=hardware_id,
        values=[KeyValue(key=str(k), value=_text(v)) for k, v in health.values.items()])


def array(stamp, statuses):
    """A DiagnosticArray with ``stamp`` (builtin_interfaces Time)."""
    msg = DiagnosticArray()
    msg.header.stamp = stamp
    msg.status = list(statuses)
    return msg


def _text(v):
    if isinstance(v, float):
        return f'{v:.6g}'
    return str(v)


def publish(node, publisher, diagnostic, health, stamp):
    """Publish ``health`` as ``node``'s status ``diagnostic`` (a msg_defs Diagnostic), named
    after the node's fully qualified name, its hardware id under the node's namespace
    (``left/flow_valve``), in a DiagnosticArray stamped ``stamp``."""
    namespace = node.get_namespace().strip('/')
    hardware_id = f'{namespace}/{diagnostic.hardware_id}' if namespace else \
        diagnostic.hardware_id
    publisher.publish(array(stamp, [status(
        diagnostic.status_name(node.get_fully_qualified_name()), hardware_id, health)]))
