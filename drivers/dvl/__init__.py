"""Doppler velocity logs: Water Linked A50 (TCP JSON) and Teledyne RDI PD0/PD6 (serial).

Pure parsers (``a50``, ``pd0``, ``pd6``, ``lines``), the conversion to the bus's body-frame
``DvlVelocity`` (``velocity``) and the driver with its reconnect rules (``driver``).
Formats: docs/protocols.md section 2.
"""
