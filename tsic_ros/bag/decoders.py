"""Message decoders per channel of a bag: :mod:`tsic_ros.bag.cdr`'s fast path where it
applies, mcap_ros2's decoder from the schema stored in the file or rclpy's generated
message classes elsewhere.

The decoders by name (`decoder=` of the reader and of the run loader): 'fast' (default)
reads WrenchStamped and JointState with :mod:`tsic_ros.bag.cdr` (struct-based, one layout
per topic) and every other type, or a schema that is not the standard definition, with
mcap_ros2; 'mcap_ros2' uses mcap_ros2 for every type (no ROS environment needed), 'rclpy'
the generated message classes. rclpy and mcap_ros2 are imported at first use.
"""

from tsic_ros.bag import cdr
from tsic_ros.exceptions import BagError

__all__ = ['DECODERS', 'CdrOrFallback', 'by_name', 'channel_decoder', 'decode_error', 'lazy']

DECODERS = ('fast', 'mcap_ros2', 'rclpy')


class _RclpyDecoders:
    """Decode with the generated message classes (rclpy.serialization)."""

    def __init__(self):
        import importlib

        from rclpy.serialization import deserialize_message
        self._import = importlib.import_module
        self._deserialize = deserialize_message

    def decoder_for(self, schema, message_encoding):
        package, _, name = schema.name.split('/')
        cls = getattr(self._import(f'{package}.msg'), name)
        deserialize = self._deserialize
        return lambda data: deserialize(data, cls)


class _McapRos2Decoders:
    """Decode with mcap_ros2's dynamic decoder from the schema text."""

    def decoder_for(self, schema, message_encoding):
        from mcap_ros2.decoder import DecoderFactory
        # A new factory per type: factories cache by schema id, and ids restart in each file.
        decoder = DecoderFactory().decoder_for('cdr', schema)
        if decoder is None:
            raise BagError(f'no ros2msg schema for {schema.name!r}')
        return decoder


class _FastDecoders(_McapRos2Decoders):
    """:mod:`cdr`'s decoder where it applies (one per topic: it keeps the topic's layout),
    mcap_ros2's elsewhere."""

    def decoder_for(self, schema, message_encoding):
        fast = cdr.decoder_for(schema.name, schema.encoding, schema.data, message_encoding)
        if fast is None:
            return super().decoder_for(schema, message_encoding)
        other = lazy(lambda: super(_FastDecoders, self).decoder_for(schema, message_encoding))

        def decode(data):
            try:
                return fast.decode(data)
            except cdr.NotPlainCdr:
                return other(data)
        return decode


def by_name(name):
    """The decoder factory of `name` (one of :data:`DECODERS`)."""
    return {'rclpy': _RclpyDecoders, 'mcap_ros2': _McapRos2Decoders,
            'fast': _FastDecoders}[name]()


def lazy(make):
    """A decode function made by make() at its first call (most are never called)."""
    decode = None

    def call(data):
        nonlocal decode
        if decode is None:
            decode = make()
        return decode(data)
    return call


def channel_decoder(factory, schema, channel, file):
    """The decode function of `factory` for a channel; BagError if there is none."""
    if schema is None:
        raise BagError(f'{file}: topic {channel.topic} has no schema')
    try:
        return factory.decoder_for(schema, channel.message_encoding)
    except BagError:
        raise
    except Exception as err:  # unknown type, unparsable schema: say which
        raise BagError(f'{file}: cannot decode type {schema.name!r} '
                       f'({err.__class__.__name__}: {err})') from None


class CdrOrFallback:
    """Per channel, the two decoders of a reader of struct items: cdr's (None unless the
    decoder is 'fast' and cdr reads the type) and the other one, for messages that cdr does
    not read (made at its first call where there is a cdr decoder).

    :param name: one of :data:`DECODERS`.
    """

    def __init__(self, name):
        self.name = name
        self._factory = None  # made at first use: 'rclpy' imports rclpy

    def _other(self, schema, channel, file):
        if self._factory is None:
            self._factory = _RclpyDecoders() if self.name == 'rclpy' else _McapRos2Decoders()
        return channel_decoder(self._factory, schema, channel, file)

    def for_channel(self, schema, channel, file):
        """(cdr decoder or None, decode function) of a channel; BagError if there is none."""
        fast = None
        if self.name == 'fast' and schema is not None:
            fast = cdr.decoder_for(schema.name, schema.encoding, schema.data,
                                   channel.message_encoding)
        if fast is None:
            return None, self._other(schema, channel, file)
        return fast, lazy(lambda: self._other(schema, channel, file))


def decode_error(file, topic, err):
    """The BagError of a message that a decoder could not read: names file and topic."""
    # cdr's messages are one line and say what is wrong; other decoders' may not be.
    detail = f': {err}' if isinstance(err, cdr.CdrError) else ''
    return BagError(f'{file}: cannot decode a {topic} message ({err.__class__.__name__}{detail})')
