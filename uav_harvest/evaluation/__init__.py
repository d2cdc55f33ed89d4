"""Monte Carlo evaluation of policies (paper §VI), its on-disk cache, per-UAV mission diagnostics and
shipping a trained policy with its evaluated numbers."""
