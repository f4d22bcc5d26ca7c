"""A daemon thread that publishes what a real-time thread put into a Mailbox.

The real-time thread (the controller's loop) never runs rclpy:
rclpy's `publish` holds the GIL for the whole call (SPEC §9). It puts each item into a
:class:`~tsic_ros.runtime.mailbox.Mailbox` and this thread hands it to `handle`, as
`realtime_tools::RealtimePublisher` does in ros2_control.

The thread polls the mailbox (:data:`POLL_S`) rather than being woken by each put: waking
a blocked thread costs the producer a cross-CPU wake-up per item. It holds the GIL for at
most about one item's messages at a time (:data:`BURST_S`, then a real sleep), so that
the producer, woken shortly before its deadline, finds the GIL free again. That holds only
if the thread is not preempted while it holds the GIL: on a loaded host a time-shared
thread is, and the producer then waits for the GIL until the scheduler comes back to it
(priority inversion through the GIL). So where the producer runs SCHED_FIFO this thread
does too, below it (`start(priority)`).
"""

import threading
import time

from tsic_ros.runtime import realtime

__all__ = ['BURST_S', 'POLL_S', 'YIELD_S', 'PublisherThread']

# The thread's poll period when the mailbox is empty, s.
POLL_S = 1e-3
# The thread publishes items back to back for at most this long, s, then sleeps (YIELD_S,
# a real sleep: only a blocked thread hands the GIL over for sure).
BURST_S = 100e-6
YIELD_S = 50e-6


class PublisherThread:
    """Hands every item of `mailbox` to `handle(item)` from a daemon thread.

    :param node: the rclpy node whose context says whether ROS is still up, and whose
        logger reports the first publishing error
    :param mailbox: the Mailbox the producer puts into
    :param handle: callable(item) that publishes it
    :param name: the thread's name
    """

    def __init__(self, node, mailbox, handle, name):
        self.mailbox = mailbox
        self.errors = 0
        """Publishing errors while ROS was up (the first one logged)."""
        self.handled = 0
        """Items taken and handed to `handle` (never reset, as `mailbox.put_count`)."""
        self.realtime_status = 'not applied'
        """What the thread got of a requested real-time priority."""
        self._node = node
        self._handle = handle
        self._name = name
        self._thread = None
        self._stopping = False

    @property
    def running(self):
        """True from :meth:`start` until :meth:`stop` ended the thread."""
        return self._thread is not None

    @property
    def ident(self):
        """The thread's `threading` ident (None when not running): for its CPU clock."""
        thread = self._thread
        return None if thread is None else thread.ident

    def start(self, priority=None):
        """Start the thread (idempotent).

        :param priority: SCHED_FIFO priority (None: the creator's policy, which it
            inherits; so call it from a thread without real-time priority).
        """
        if self._thread is not None:
            return
        self._stopping = False
        self.realtime_status = 'not applied'
        self._thread = threading.Thread(target=self._run, args=(priority,), name=self._name,
                                        daemon=True)
        self._thread.start()

    def stop(self, timeout_s=5.0):
        """Publish what the mailbox still holds and end the thread (idempotent).

        :returns: True if the thread ended within `timeout_s` s
        """
        thread = self._thread
        if thread is None:
            return True
        self._stopping = True
        self.mailbox.ring()
        thread.join(timeout_s)
        ended = not thread.is_alive()
        if ended:
            self._thread = None
        return ended

    def flush(self, timeout_s=1.0):
        """Wait until every item put so far has been handled.

        :returns: True if it was within `timeout_s` s (always True when not running)
        """
        box = self.mailbox
        deadline = time.monotonic() + timeout_s
        while self._thread is not None and self.handled < box.put_count:
            if time.monotonic() > deadline:
                return False
            time.sleep(POLL_S)
        return True

    def _run(self, priority):
        if priority is not None:
            self.realtime_status = realtime.fifo(priority)
        box, monotonic, sleep = self.mailbox, time.monotonic, time.sleep
        take, handle = box.take, self._handle
        while True:
            item = take()
            if item is None:
                if self._stopping:
                    return
                box.wait(POLL_S)
                continue
            burst_end = monotonic() + BURST_S
            while item is not None:
                try:
                    handle(item)
                except Exception as exc:  # noqa: BLE001 - rclpy raises its RCLError
                    if not self._node.context.ok():
                        return  # ROS shut down under the producer: stopping, not a fault
                    self.errors += 1
                    if self.errors == 1:
                        self._node.get_logger().error(f'{self._name}: publishing failed: '
                                                      f'{exc!r}')
                self.handled += 1
                if monotonic() > burst_end:
                    break
                item = take()
            if item is not None and len(box):
                # A backlog: let a producer that waits for the GIL have it first.
                sleep(YIELD_S)
