"""A bounded hand-off from the control loop to one consumer thread that cannot block the loop.

As `realtime_tools::RealtimePublisher` does in ros2_control, the loop never waits on ROS:
it puts each cycle's sample into a :class:`Mailbox` and a publisher thread drains it. A
full mailbox refuses the *new* item and counts it (`dropped`); nothing the consumer does
can make :meth:`Mailbox.put` wait. `collections.deque` appends and pops are atomic under
the GIL, so producer and consumer share no lock at all.

The consumer sleeps in :meth:`Mailbox.wait`: by default a plain timed sleep (a poll), or,
with ``notify=True``, a doorbell that :meth:`~Mailbox.put` rings so that the consumer wakes
at once. The doorbell is a bare lock used as a binary semaphore (one C call, no Python
condition variable), but waking a blocked thread is a cross-CPU futex wake: measured on
this project's shared 2-core VM (a put after a 0.5 ms sleep, as in a paced loop) it costs
the *producer* ~6 µs more CPU per put than a polled mailbox (a `threading.Event` set by
each put: ~16–23 µs more), which is why the controller's publisher polls instead.

Single producer, single consumer. Standard library only (runtime layer, no ROS).
"""

import collections
import threading
import time

__all__ = ['Mailbox']


class Mailbox:
    """A FIFO of at most `capacity` items between one producer and one consumer thread.

    Counters (each written by one thread only, so none needs a lock):

    - `put_count`: items accepted by :meth:`put`
    - `dropped`: items refused because the mailbox was full
    - `taken`: items handed to the consumer by :meth:`take` / :meth:`drain`
    - `high_water`: the most items ever waiting at once

    :param capacity: the most items waiting at once (≥ 1)
    :param notify: ring a doorbell on every put so that :meth:`wait` returns at once
        (costs the producer a thread wake-up per put); False: :meth:`wait` just sleeps
    :raises ValueError: for a capacity below 1
    """

    def __init__(self, capacity, notify=False):
        if isinstance(capacity, bool) or not isinstance(capacity, int) or capacity < 1:
            raise ValueError(f'capacity must be an integer >= 1, got {capacity!r}')
        self.capacity = capacity
        self.notify = bool(notify)
        self.put_count = 0
        self.dropped = 0
        self.taken = 0
        self.high_water = 0
        self._items = collections.deque()
        # Locked = nothing to report; the producer releases it to wake the consumer, which
        # re-locks it by acquiring (a binary semaphore: Lock.release from any thread).
        self._doorbell = threading.Lock()
        self._doorbell.acquire()

    # -- producer --------------------------------------------------------------------------

    def put(self, item):
        """Append `item` unless the mailbox is full; never blocks.

        :returns: True if accepted, False if dropped (counted in `dropped`)
        """
        items = self._items
        waiting = len(items) + 1
        if waiting > self.capacity:
            self.dropped += 1
            return False
        items.append(item)
        self.put_count += 1
        if waiting > self.high_water:
            self.high_water = waiting
        if self.notify:
            self.ring()
        return True

    def ring(self):
        """Wake the consumer's :meth:`wait` now (any thread may call it; never blocks)."""
        doorbell = self._doorbell
        if doorbell.locked():
            try:
                doorbell.release()
            except RuntimeError:  # rung twice at once (put and a stop): already awake
                pass

    # -- consumer --------------------------------------------------------------------------

    def take(self):
        """The oldest item, or None when the mailbox is empty."""
        try:
            item = self._items.popleft()
        except IndexError:
            return None
        self.taken += 1
        return item

    def drain(self, max_n=None):
        """The waiting items, oldest first (at most `max_n`; None: all of them)."""
        items = self._items
        n = len(items) if max_n is None else min(max_n, len(items))
        out = [items.popleft() for _ in range(n)]
        self.taken += n
        return out

    def wait(self, timeout_s):
        """Sleep until the doorbell rings (``notify=True``) or `timeout_s` s have passed.

        Returns at once if the mailbox holds something; with ``notify=False`` it otherwise
        sleeps the whole timeout (the consumer polls).

        :returns: True if the mailbox holds something now
        """
        if self._items:
            return True
        if self.notify:
            # A put between the check above and here released the doorbell already: this
            # acquire then returns at once, so no wake-up is lost.
            self._doorbell.acquire(timeout=max(0.0, timeout_s))
        elif timeout_s > 0.0:
            time.sleep(timeout_s)
        return bool(self._items)

    def __len__(self):
        return len(self._items)

    def counters(self):
        """{'put', 'dropped', 'taken', 'waiting', 'high_water', 'capacity'} for diagnostics."""
        return {'put': self.put_count, 'dropped': self.dropped, 'taken': self.taken,
                'waiting': len(self._items), 'high_water': self.high_water,
                'capacity': self.capacity}
