"""A callback group the executor never runs: its subscriptions are taken directly.

An executor delivers each message through a wait-set rebuild (a third of a core at 2 kHz
here, SPEC §9); a node that drains a busy subscription itself (`subscription.take()` in a
loop, several messages per wake-up) puts it in this group so the executor leaves it alone.
"""

from rclpy.callback_groups import CallbackGroup

__all__ = ['TakenDirectly']


class TakenDirectly(CallbackGroup):
    """Never executable: the node takes these subscriptions' messages itself."""

    def can_execute(self, entity):
        return False

    def beginning_execution(self, entity):
        return False

    def ending_execution(self, entity):
        pass
