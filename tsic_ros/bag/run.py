"""The arrays of a tsic_ros run: its series (controller state, ground truth, torque sensor,
external torque, joint states) read from a bag in one streaming pass.

Only scalars are kept, appended into `array` buffers and handed out as numpy arrays. Where
cdr reads a channel, the messages of a block that share one layout are read at once as
numpy rows, the others one by one; the other types and decoders are those of
:mod:`tsic_ros.bag.decoders`. Times are integers in nanoseconds.
"""

import math
from array import array

from tsic_ros import topics
from tsic_ros.bag import cdr, decoders, scanner
from tsic_ros.bag.reader import BagReader
from tsic_ros.exceptions import BagError

__all__ = ['DEFAULT_SERIES', 'SERIES', 'Run', 'load_run']

# series name -> (topic, kind): 'labelled' JointState records values by name, 'wrench'
# keeps torque.z, 'joint' the JointState arrays of the (single) joint.
SERIES = {
    'controller_state': (topics.CONTROLLER_STATE, 'labelled'),
    'ground_truth': (topics.GROUND_TRUTH, 'labelled'),
    'torque_sensor': (topics.TORQUE_SENSOR, 'wrench'),
    'external_torque': (topics.EXTERNAL_TORQUE, 'wrench'),
    'joint_states': (topics.JOINT_STATES, 'joint'),
}


class Run(dict):
    """Series name -> {field: numpy array}, sorted by stamp, plus what the bag said.

    Every series has `t_ns` (int64 header stamp, or the log time where a message has no
    stamp). Attributes: path, counts {topic: messages}, message_count, truncated (files
    cut short), log_start_ns / log_end_ns (receive times).
    """

    path = ''
    counts = None
    message_count = 0
    truncated = ()
    log_start_ns = None
    log_end_ns = None


class _Accumulator:
    """Scalars of one series, appended into array('d') / array('q'): per decoded message
    (:meth:`add`), per message read by cdr (:meth:`add_items`) or per many (:meth:`add_rows`).

    :param fields: names of the fields to keep (None = all).
    """

    def __init__(self, kind, fields=None):
        self.kind = kind
        self.t = array('q')
        self.fields = {}
        self._keep = None if fields is None else frozenset(fields)
        self._names = None
        self._appenders = None
        # The plan for the current cdr layout: (array, append, item index) of the fields it
        # has, (array, append) of those it lacks (NaN).
        self._layout = None
        self._present = self._missing = ()

    def _field(self, name):
        """The array of field `name`, or None if it is not kept."""
        arr = self.fields.get(name)
        if arr is None:
            if self._keep is not None and name not in self._keep:
                return None
            # A label first seen mid-run: earlier samples did not have it.
            arr = array('d', [math.nan]) * len(self.t)
            self.fields[name] = arr
            self._layout = None  # plans made before do not know this field
        return arr

    def add(self, stamp_ns, msg):
        """A decoded message (mcap_ros2, rclpy or cdr namedtuples)."""
        n = len(self.t)
        if self.kind == 'wrench':
            self._append('tau_nm', msg.wrench.torque.z)
        elif self.kind == 'joint':
            for name in ('position', 'velocity', 'effort'):
                values = getattr(msg, name)
                self._append(name, values[0] if len(values) else math.nan)
        else:
            names = msg.name
            values = msg.position
            if names != self._names:
                self._names = list(names)
                self._appenders = [self._field(k) for k in self._names]
            for arr, value in zip(self._appenders, values):
                if arr is not None:
                    arr.append(value)
        for arr in self.fields.values():
            if len(arr) <= n:  # a label this message lacks
                arr.append(math.nan)
        self.t.append(stamp_ns)

    def _append(self, name, value):
        arr = self._field(name)
        if arr is not None:
            arr.append(value)

    def add_items(self, stamp_ns, layout, items):
        """A message read by :mod:`cdr`: its layout and struct items."""
        if layout is not self._layout:
            self._plan(layout)
        for _, append, index in self._present:
            append(items[index])
        for _, append in self._missing:
            append(math.nan)
        self.t.append(stamp_ns)

    def add_rows(self, stamps_ns, layout, rows):
        """Messages of one cdr layout at once: their stamps and (n, size) uint8 rows."""
        import numpy as np
        if layout is not self._layout:
            self._plan(layout)
        # array.frombytes takes a buffer of bytes: the numpy arrays viewed as uint8.
        for arr, _, index in self._present:
            arr.frombytes(layout.column(rows, index).view(np.uint8))
        if self._missing:
            nan = np.full(len(stamps_ns), math.nan)
            for arr, _ in self._missing:
                arr.frombytes(nan.view(np.uint8))
        self.t.frombytes(np.ascontiguousarray(stamps_ns, dtype=np.int64).view(np.uint8))

    def _plan(self, layout):
        fields = layout.fields
        sources = {}  # field name -> item index, None where the layout has no value
        if self.kind == 'wrench':
            sources['tau_nm'] = fields['torque'][0] + 2
        elif self.kind == 'joint':
            for name in ('position', 'velocity', 'effort'):
                sources[name] = fields[name][0] if name in fields else None
        else:
            start, stop = fields.get('position', (0, 0))
            for i, name in enumerate(layout.names):
                sources.setdefault(name, start + i if i < stop - start else None)
        present = []
        for name, index in sources.items():
            arr = self._field(name)
            if arr is not None and index is not None:
                present.append((arr, arr.append, index))
        self._present = tuple(present)
        self._missing = tuple((arr, arr.append) for name, arr in self.fields.items()
                              if sources.get(name) is None)
        self._layout = layout

    def arrays(self):
        import numpy as np
        # Views of the arrays' buffers (no copy); reordered only if stamps go back in time.
        t = np.frombuffer(self.t, dtype=np.int64) if len(self.t) else \
            np.empty(0, dtype=np.int64)
        out = {'t_ns': t}
        for name, arr in self.fields.items():
            out[name] = np.frombuffer(arr, dtype=float) if len(arr) else np.empty(0)
        if t.size > 1 and not np.all(t[1:] >= t[:-1]):
            order = np.argsort(t, kind='stable')
            for name in out:
                out[name] = out[name][order]
        return out


def _stamp_ns(msg, log_time_ns):
    stamp = msg.header.stamp
    ns = stamp.sec * 1_000_000_000 + stamp.nanosec
    return ns if ns else log_time_ns


# Fewer messages of a channel in a block are read one by one.
_MIN_ROWS = 16


def _row_dtype(size):
    """A Message record from 8 bytes before its content, with `size` bytes of message."""
    import numpy as np
    return np.dtype([('length', '<u8'), ('channel_id', '<u2'), ('sequence', '<u4'),
                     ('log_time', '<u8'), ('publish_time', '<u8'), ('data', 'u1', (size,))])


def _read_rows(acc, fast, block, starts):
    """Add the messages at `starts` at once if they all have the decoder's layout.

    :returns: (first, last) log time, or None (nothing added) if a message does not fit.
    """
    import numpy as np
    layout = fast.layout
    if layout is None:
        length, _ = scanner.MESSAGE_AT.unpack_from(block, starts[0] - 8)
        try:
            layout, _ = fast.read(block[starts[0] + scanner.MESSAGE_HEAD:starts[0] + length])
        except cdr.CdrError:
            return None  # reported by _read_each
    dtype = _row_dtype(layout.size)
    joined = b''.join([block[start - 8:start - 8 + dtype.itemsize] for start in starts])
    if len(joined) != dtype.itemsize * len(starts):  # the block ends in the last message
        return None
    table = np.frombuffer(joined, dtype=dtype)
    rows = table['data']
    if not (np.all(table['length'] >= scanner.MESSAGE_HEAD + layout.size)
            and np.all(layout.match_rows(rows))):
        return None
    log_times = table['log_time'].astype(np.int64)
    stamps = layout.stamps(rows)
    acc.add_rows(np.where(stamps != 0, stamps, log_times), layout, rows)
    return int(log_times.min()), int(log_times.max())


def _read_each(acc, fast, decode, block, starts, topic, file):
    """Add the messages at `starts` one by one; returns their (first, last) log time."""
    first, last = math.inf, -math.inf
    for start in starts:
        length, log_time = scanner.MESSAGE_AT.unpack_from(block, start - 8)
        data = block[start + scanner.MESSAGE_HEAD:start + length]
        items = None
        if fast is not None:
            try:
                layout, items = fast.read(data)
            except cdr.NotPlainCdr:
                pass  # for the other decoder
            except cdr.CdrError as err:
                raise decoders.decode_error(file, topic, err) from None
        if items is not None:
            stamp = items[cdr.STAMP_SEC] * 1_000_000_000 + items[cdr.STAMP_NANOSEC]
            acc.add_items(stamp or log_time, layout, items)
        else:
            try:
                msg = decode(data)
            except Exception as err:  # a decoder error names no file: add it
                raise decoders.decode_error(file, topic, err) from None
            acc.add(_stamp_ns(msg, log_time), msg)
        first = min(first, log_time)
        last = max(last, log_time)
    return first, last


# What the metrics and figures use; /joint_states repeats controller_state's angle, and
# skipping its decoding saves a fifth of the reading time.
DEFAULT_SERIES = ('controller_state', 'ground_truth', 'torque_sensor', 'external_torque')


def load_run(path, require=(topics.CONTROLLER_STATE,), decoder='fast',
             series=DEFAULT_SERIES, fields=None):
    """Read the tsic_ros series of a bag in one streaming pass (only scalars are kept).

    :param require: topics that must have messages, else BagError.
    :param series: names of :data:`SERIES` to keep (the others are only counted).
    :param fields: {series name: names of the fields to keep}; a series not in it keeps
        every field (default: all). `t_ns` is always kept.
    :returns: :class:`Run`.
    :raises BagError: bad path, not MCAP, corrupt, empty bag, required topics missing.
    """
    reader = BagReader(path, decoder=decoder)
    known = reader.topics()
    if known is not None and known:
        missing = [t for t in require if t not in known]
        if missing:
            raise BagError(f'{path}: bag has no {", ".join(missing)} topic '
                           f'(topics: {", ".join(sorted(known)) or "none"})')
    fields = fields or {}
    by_topic = {SERIES[name][0]: (name, _Accumulator(SERIES[name][1], fields.get(name)))
                for name in series}
    choose = decoders.CdrOrFallback(decoder)
    by_type = {}  # (topic, type): (cdr decoder, other decoder), across files

    def prepare(topic, schema, channel, file):
        key = (topic, schema.name if schema is not None else '')
        found = by_type.get(key)
        if found is None:
            found = by_type[key] = choose.for_channel(schema, channel, file)
        return (by_topic[topic][1],) + found + (topic, file)

    log_start, log_end = math.inf, -math.inf
    for block, batches in reader.batches(by_topic, prepare):
        for (acc, fast, decode, topic, file), starts in batches:
            span = None
            if fast is not None and len(starts) >= _MIN_ROWS:
                span = _read_rows(acc, fast, block, starts)
            if span is None:
                span = _read_each(acc, fast, decode, block, starts, topic, file)
            log_start = min(log_start, span[0])
            log_end = max(log_end, span[1])
    total = sum(reader.counts.values())
    if total == 0:
        raise BagError(f'{path}: empty bag (no messages)')
    missing = [t for t in require if not reader.counts.get(t)]
    if missing:
        raise BagError(f'{path}: no messages on {", ".join(missing)} '
                       f'(topics: {", ".join(sorted(reader.counts))})')
    run = Run()
    for name, acc in by_topic.values():
        if len(acc.t):
            run[name] = acc.arrays()
    run.path = reader.path
    run.counts = dict(reader.counts)
    run.message_count = total
    run.truncated = list(reader.truncated)
    run.log_start_ns = log_start if log_end >= log_start else None
    run.log_end_ns = log_end if log_end >= log_start else None
    return run
