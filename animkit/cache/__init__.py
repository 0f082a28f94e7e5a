"""The .akc vertex-cache codec: quantize → predict (spatial/temporal) → zstd, seekable by group.

Public API: ``encode`` (whole array), ``Encoder`` (streaming, group by group), ``encode_group`` +
``container.ContainerWriter`` (for parallel encoders), ``decode``, ``CacheReader``, and at studio
scale ``encode_parallel`` (one cache's groups in processes or on Dask) and ``encode_many`` (many
caches, failures isolated). The bitstream
is specified in data_formats/akc.md.
"""

from .codec import Encoder, EncodeStats, encode, encode_group
from .parallel import EncodeSummary, JobResult, encode_many, encode_parallel, expand_inputs
from .reader import CacheReader, decode

__all__ = [
    "encode", "decode", "CacheReader", "Encoder", "EncodeStats", "encode_group",
    "encode_parallel", "encode_many", "EncodeSummary", "JobResult", "expand_inputs",
]
