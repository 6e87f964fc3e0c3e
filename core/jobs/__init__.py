"""What front ends set and run: the settings they may set (options), job files (jobfile), and
progress lines for front ends without a progress bar (progress)."""
