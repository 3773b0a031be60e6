"""Looking at a run: its layout, metrics, figures, report, exports, the page and Foxglove."""
