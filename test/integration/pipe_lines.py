"""A child process's output, read line by line in a thread, waited on with a timeout."""

import re
import threading
import time


class PipeLines:
    """The lines of `stream` (a text pipe), collected as they come until EOF."""

    def __init__(self, stream):
        self.lines = []
        self.closed = False
        self._cond = threading.Condition()
        self._thread = threading.Thread(target=self._read, args=(stream,), daemon=True)
        self._thread.start()

    def _read(self, stream):
        for line in stream:
            with self._cond:
                self.lines.append(line.rstrip('\n'))
                self._cond.notify_all()
        with self._cond:
            self.closed = True
            self._cond.notify_all()

    def wait_for(self, pattern, timeout_s):
        """The first match of regex `pattern` in a line, or None (timeout or EOF)."""
        regex = re.compile(pattern)
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                for line in self.lines:
                    match = regex.search(line)
                    if match:
                        return match
                remaining = deadline - time.monotonic()
                if self.closed or remaining <= 0:
                    return None
                self._cond.wait(remaining)

    def text(self):
        """Everything read so far, one line per line."""
        with self._cond:
            return '\n'.join(self.lines)

    def until_closed(self, timeout_s=10.0):
        """Everything, once the pipe closed (or `timeout_s` passed)."""
        self._thread.join(timeout_s)
        return self.text()
