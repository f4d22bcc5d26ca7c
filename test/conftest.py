"""Test-tree configuration: keep the real-vcan tests out of host runs.

``test/integration/vcan/`` needs a kernel with SocketCAN and a ``vcan0`` link; it is only
collected when ``TSIC_VCAN_GUEST=1`` (set by ``test/vcan_vm/run.py``, which provides that
bus).  On the host, ``test/integration/test_vcan_suite.py`` runs it through the runner.
"""

import os

collect_ignore = [] if os.environ.get('TSIC_VCAN_GUEST') == '1' else ['integration/vcan']
