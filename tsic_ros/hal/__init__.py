"""tsic_ros.hal layer (SPEC §2): the CAN contract and the hardware objects on top of it.

- ``codec``: fast encode / decode of the frames of ``hw/tsic.dbc``, IDs by node id.
- ``faults``: drive states, fault codes, EMCY codes (the DBC's value tables).
- ``transport``: ``CanTransport``, raw frames over any python-can interface, counters.
- ``drive``: ``DriveLink``, the controller's end: SYNC, collect replies, torque command.
- ``device``: ``DeviceEndpoint``, the drive / sensor end (virtual plant, tests).
- ``encoder``: ``Encoder``, counts ↔ rad.

Submodules are imported explicitly (``from tsic_ros.hal.drive import DriveLink``), so that
using the codec alone does not load python-can.
"""
