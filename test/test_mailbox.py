"""The loop's hand-off: order kept, a full mailbox drops the new item and counts it, put
never waits for the consumer (threads are synchronised by events and joins, never sleeps).
"""

import threading

import pytest

from tsic_ros.runtime.mailbox import Mailbox

JOIN_S = 30.0  # generous: the machine is shared; a hang still fails


def test_items_come_out_in_order_and_are_counted():
    box = Mailbox(200)
    assert all(box.put(i) for i in range(100))
    assert len(box) == 100
    assert box.drain(10) == list(range(10))
    assert box.take() == 10
    assert box.drain() == list(range(11, 100))
    assert box.take() is None and box.drain() == []
    assert box.counters() == {'put': 100, 'dropped': 0, 'taken': 100, 'waiting': 0,
                              'high_water': 100, 'capacity': 200}


def test_a_full_mailbox_drops_the_new_item_and_counts_it():
    box = Mailbox(3)
    assert [box.put(x) for x in 'abcde'] == [True, True, True, False, False]
    assert box.dropped == 2 and box.put_count == 3 and box.high_water == 3
    assert box.drain() == ['a', 'b', 'c']  # the old items stay, the new ones went
    assert box.put('f') and box.drain() == ['f']
    assert box.high_water == 3 and box.dropped == 2


@pytest.mark.parametrize('capacity', [0, -1, 2.5, True, None])
def test_capacity_must_be_a_positive_integer(capacity):
    with pytest.raises(ValueError, match='capacity'):
        Mailbox(capacity)


def test_put_never_waits_for_a_consumer():
    """A producer with nobody draining finishes at once: the surplus is dropped."""
    box = Mailbox(100)
    producer = threading.Thread(target=lambda: [box.put(i) for i in range(10000)])
    producer.start()
    producer.join(JOIN_S)
    assert not producer.is_alive()
    assert box.put_count == 100 and box.dropped == 9900
    assert box.drain() == list(range(100))


@pytest.mark.parametrize('notify', [False, True])
def test_a_consumer_thread_receives_everything_in_order(notify):
    n = 5000
    box = Mailbox(n, notify=notify)
    received = []
    done = threading.Event()

    def consume():
        while len(received) < n:
            received.extend(box.drain())
            box.wait(0.001)
        done.set()

    consumer = threading.Thread(target=consume, daemon=True)
    consumer.start()
    for i in range(n):
        assert box.put(i)
    assert done.wait(JOIN_S)
    consumer.join(JOIN_S)
    assert received == list(range(n))
    assert box.taken == n and box.dropped == 0


def test_the_doorbell_wakes_a_waiting_consumer():
    """With notify, wait() returns on the put, long before its timeout."""
    box = Mailbox(4, notify=True)
    waiting, woke = threading.Event(), threading.Event()
    result = {}

    def consume():
        waiting.set()
        result['ready'] = box.wait(600.0)
        woke.set()

    consumer = threading.Thread(target=consume, daemon=True)
    consumer.start()
    assert waiting.wait(JOIN_S)
    box.put('x')
    assert woke.wait(JOIN_S)
    assert result['ready'] is True and box.take() == 'x'


def test_ring_wakes_a_consumer_without_an_item():
    box = Mailbox(4, notify=True)
    woke = threading.Event()
    result = {}

    def consume():
        result['ready'] = box.wait(600.0)
        woke.set()

    threading.Thread(target=consume, daemon=True).start()
    box.ring()
    box.ring()  # rung twice: still one wake-up, no error
    assert woke.wait(JOIN_S)
    assert result['ready'] is False


def test_wait_returns_at_once_when_something_is_waiting():
    for notify in (False, True):
        box = Mailbox(2, notify=notify)
        assert box.wait(0.0) is False
        box.put(1)
        assert box.wait(600.0) is True
