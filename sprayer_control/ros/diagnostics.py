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
    after the node's fully qualified name, in a DiagnosticArray stamped ``stamp``."""
    publisher.publish(array(stamp, [status(
        diagnostic.status_name(node.get_fully_qualified_name()), diagnostic.hardware_id,
        health)]))
