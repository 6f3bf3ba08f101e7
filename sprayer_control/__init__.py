"""Controllers for the sprayer loops: constrained GPC for the spray-liquid flow."""
