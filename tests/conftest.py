"""Suite-wide setup.

A shell starts a background job (`make test &`, a CI step run in the background) with SIGINT
ignored, and an ignored signal stays ignored across exec: every `dynobs` process a test
starts would then ignore the Ctrl-C that the SIGINT tests send it, and Python would not even
install its KeyboardInterrupt handler. Handling SIGINT here (Python's own default handler)
makes every child start with the default disposition again, as it does from a terminal.
"""

from __future__ import annotations

import signal

if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)
