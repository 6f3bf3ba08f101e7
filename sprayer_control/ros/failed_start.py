"""A node whose constructor fails destroys the node it made before the error leaves it."""

import functools


def destroy_on_failed_start(init):
    """Decorate a node class's ``__init__``: when it raises (a bad parameter, a refused
    design) after rclpy has made the node, the node is destroyed before the error goes on.

    Why: the half-built node is not returned to anyone who could destroy it; the error's
    traceback keeps it, and the garbage collector finalises it at some later moment, most
    often after its context has been shut down. Destroying the DDS participant then can spin
    for ever in Fast DDS (seen once in the test suite: ``rcl_node_fini`` under the collector,
    ``DomainParticipant::set_listener`` never returning). Nested subclasses may each be
    decorated: the node is destroyed once, by the innermost failing ``__init__``.
    """
    @functools.wraps(init)
    def guarded(self, *args, **kwargs):
        try:
            init(self, *args, **kwargs)
        except BaseException:
            _destroy_half_built(self)
            raise
    return guarded


def _destroy_half_built(node):
    if getattr(node, '_start_failed', False) or getattr(node, '_Node__node', None) is None:
        return                   # destroyed already, or rclpy never made the node
    node._start_failed = True
    try:
        node.destroy_node()
    except AttributeError:
        # rclpy's own Node.__init__ stopped before its last step (the type description
        # service), where destroy_node stops too: the node's entities are destroyed by then,
        # and the handle is what is left.
        node._Node__node.destroy_when_not_in_use()
