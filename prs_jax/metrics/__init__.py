"""prs_jax.metrics: evaluation measures (host-side numpy + libigl, except the field measures).

* :mod:`~prs_jax.metrics.sampling` - uniform surface samples, closest points on a mesh.
* :mod:`~prs_jax.metrics.surface` - distance / normals Precision, Recall, F-score, globally and
  within δ = 2λ of GT sharp features (the paper's five-step procedure), Chamfer, Hausdorff,
  markdown tables.
* :mod:`~prs_jax.metrics.features` - exact point-to-segment distances (brute force and KD-tree),
  and the field-estimation measures (numpy or jax, jittable).
* :mod:`~prs_jax.metrics.render` - headless renders, RMSE_v / LPIPS_v, normal-error figures.

Units: λ is the sampling distance (voxel size); measures in percent unless stated.
"""

from prs_jax.metrics.features import (
                                      direction_field_measures,
                                      distance_field_measures,
                                      flip_iou,
                                      point_segment_distance,
                                      point_segment_distance_auto,
                                      point_segment_distance_kdtree,
                                      snap_target_error,
)
from prs_jax.metrics.render import (
                                      lpips_available,
                                      normal_error_colors,
                                      perceptual_measures,
                                      rasterize,
                                      render_views,
                                      save_error_figure,
                                      view_directions,
)
from prs_jax.metrics.sampling import closest_points, face_areas, face_normals, sample_surface
from prs_jax.metrics.surface import feature_segments, format_table, surface_measures

__all__ = [
    "closest_points", "direction_field_measures", "distance_field_measures", "face_areas",
    "face_normals", "feature_segments", "flip_iou", "format_table", "lpips_available",
    "normal_error_colors", "perceptual_measures", "point_segment_distance",
    "point_segment_distance_auto", "point_segment_distance_kdtree", "rasterize",
    "render_views", "sample_surface", "save_error_figure", "snap_target_error",
    "surface_measures", "view_directions",
]
