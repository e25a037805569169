"""Controllers and operators behind one small interface (docs/design.md section 2)."""
