"""Open garments (lecture 01): moved to ``vatutor.clothing``; this module keeps the old import path."""
from .clothing import GARMENTS, boundary_edges, garment, garment_from_body, garment_region

__all__ = ["GARMENTS", "garment_region", "garment_from_body", "garment", "boundary_edges"]
