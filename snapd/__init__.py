"""snapd: the sensor network access point that localizes a wireless sensor network from RSSI."""

__version__ = "0.1.0"
