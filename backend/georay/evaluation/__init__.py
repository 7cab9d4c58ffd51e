"""Evaluation: reference readers, the scorer (DESIGN.md §6), reports, control points, the held-out protocol."""
