"""Dataparsers for nvsmask3d, registered with nerfstudio under ``nerfstudio.dataparser_configs``.

Kept light: importing this module defines configs only (no file access, no heavy work).
"""

from nerfstudio.plugins.registry_dataparser import DataParserSpecification

from nvsmask3d.data.replica import ReplicaDataParser, ReplicaDataParserConfig

replica_dataparser = DataParserSpecification(
    config=ReplicaDataParserConfig(),
    description="Replica (OpenYOLO3D or NICE-SLAM release, detected automatically); world = mesh frame in metres, "
    "points = mesh vertices in file order, or fused from the RGB-D frames when there is no mesh",
)

__all__ = ["ReplicaDataParser", "ReplicaDataParserConfig", "replica_dataparser"]
