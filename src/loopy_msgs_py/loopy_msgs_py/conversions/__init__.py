"""Conversions between ROS messages and numpy; every converter raises ``ConversionError`` on a malformed message."""


class ConversionError(ValueError):
    """A message whose size, step, layout or encoding does not describe a valid array."""
