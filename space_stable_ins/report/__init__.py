"""Plots of the studies and the self-contained HTML report (PNG, matplotlib Agg)."""
