"""Reports and figures: the only place matplotlib is imported (Agg canvas, no pyplot state)."""
