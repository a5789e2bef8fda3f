"""Clothing generated in code from the body: open garments (lecture 01) and clothed scans (lecture 08).

One idea twice: a garment is a region of the body (a joint set plus a height band,
``regions``) offset outward along the body's normals. Open sheets (``sheets``: shirt,
shorts) leave the boundary open; outfits (``outfits``: a wide shirt that sags under
gravity, a skirt that hangs from the waist) give clothed surfaces whose scans
(``scans``) lecture 08 learns from. ``topology`` holds the mesh helpers (edges,
boundaries, components, UV islands and seams, smoothing).
"""
from __future__ import annotations

from .outfits import GRAVITY, OUTFITS, ClothedMesh, Outfit, clothed_mesh, garment_fields, outfit
from .regions import GARMENTS, REGIONS, garment_region
from .scans import GarmentTemplate, clothed_scan, garment_template, skin_template
from .sheets import garment, garment_from_body
from .topology import boundary_edges, edge_keys, largest_component, seam_edges, uv_islands

__all__ = ["Outfit", "OUTFITS", "outfit", "ClothedMesh", "garment_fields", "clothed_mesh",
           "clothed_scan", "GarmentTemplate", "garment_template", "skin_template",
           "REGIONS", "GARMENTS", "garment_region", "garment_from_body", "garment", "boundary_edges",
           "edge_keys", "largest_component", "seam_edges", "uv_islands", "GRAVITY"]
