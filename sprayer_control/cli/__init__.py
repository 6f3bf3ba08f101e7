"""The console scripts: one module per command (sprayer-gpc-design, sprayer-tune-boom...)."""
