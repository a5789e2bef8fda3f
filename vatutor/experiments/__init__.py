"""Seeded experiments behind each lecture's claims, one module per lecture (``lectureNN.py``).

Concept modules hold ops, fields and models; the runs that measure what a
lecture claims live here. Notebooks print their numbers and tests check
the direction of each claim.
"""
