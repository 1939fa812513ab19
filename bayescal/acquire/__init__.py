"""Acquisition over a serial port: the session, the wire parser, the live status,
the guidance (which way to turn next: guidance, guidespec, live) and a fake
device for tests and demos (fakedevice)."""

from bayescal.acquire.session import MAX_T_LEAD_S, NO_DATA_EXIT, StopFlag, acquire

__all__ = ["MAX_T_LEAD_S", "NO_DATA_EXIT", "StopFlag", "acquire"]
