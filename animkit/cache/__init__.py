"""The .akc vertex-cache codec: quantize → predict (spatial/temporal) → zstd, seekable by group.

Public API: ``encode`` (whole array), ``Encoder`` (streaming, group by group), ``encode_group`` +
``container.ContainerWriter`` (for parallel encoders), ``decode``, ``CacheReader``. The bitstream
is specified in data_formats/akc.md.
"""

from .codec import Encoder, EncodeStats, encode, encode_group
from .reader import CacheReader, decode

__all__ = ["encode", "decode", "CacheReader", "Encoder", "EncodeStats", "encode_group"]
