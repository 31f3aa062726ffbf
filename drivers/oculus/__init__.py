"""Blueprint Subsea Oculus M-series multibeam sonar (M750d, M1200d): wire protocol and driver.

``protocol`` is pure parsing/encoding (no sockets, no bus); ``driver`` owns the UDP status
listener, the TCP data link and the reconnect rules, and publishes ``sonar/ping``.
Byte layouts: docs/protocols.md section 1.
"""
