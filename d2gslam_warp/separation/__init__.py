"""Dynamic/static separation (paper Sec. 3.B): residuals, connected components, motion masks."""
