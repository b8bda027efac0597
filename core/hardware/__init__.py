"""The receiver hardware link: protocol, parser, serial transport, discovery, simulator.

Qt-free; the GUI runs :class:`~core.hardware.transport.ReceiverLink` in a worker.
"""
