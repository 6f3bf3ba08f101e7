"""The demos behind make demo and make psf-cases: tables and figures of the seed scenarios."""
