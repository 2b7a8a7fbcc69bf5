"""EvHDR-NeRF: HDR radiance fields from single-exposure frames and colour events."""

__version__ = "0.1.0"
