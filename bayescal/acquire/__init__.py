"""Acquisition over a serial port: the session, the wire parser, the live status
line and a fake device for tests and demos."""

from bayescal.acquire.session import MAX_T_LEAD_S, NO_DATA_EXIT, StopFlag, acquire

__all__ = ["MAX_T_LEAD_S", "NO_DATA_EXIT", "StopFlag", "acquire"]
