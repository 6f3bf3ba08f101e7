"""Reading the contract's messages into the ROS-free conditioners, for every node."""

import msg_defs
from sprayer_control.common.conditioning import REASONS


def offer_joint(topic, msg, field, now_ns, offer, refuse, warn, scale=1.0):
    """Read ``topic``'s joint entry of the JointState ``msg`` (its ``field``: 'position',
    'velocity' or 'effort'), times ``scale``, and hand it to ``offer(now_ns, stamp_ns,
    value)``; a message without the entry is refused as 'wrong_source', one without the
    value as 'malformed' (``refuse(reason)``). A refusal is logged through ``warn``
    (a :class:`~sprayer_control.common.health.ThrottledWarning`). Returns the reason or
    None."""
    value = None
    if topic.joint not in msg.name:
        reason = refuse('wrong_source')
    else:
        try:
            value = msg_defs.joint_value(topic, msg, field) * scale
        except ValueError:
            reason = refuse('malformed')
        else:
            reason = offer(now_ns, msg_defs.stamp_ns(msg), value)
    if reason is not None:
        shown = '' if value is None else f' ({value!r})'
        warn.warn(f'ignored {topic.name}{shown}: {REASONS.get(reason, reason)}')
    return reason
