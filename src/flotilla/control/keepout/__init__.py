"""Keep-out rows shared by the QP families (temporary package: the floor-plan move brings its own)."""
