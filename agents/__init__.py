"""Controllers and operators behind one small interface (DESIGN.md section 2)."""
