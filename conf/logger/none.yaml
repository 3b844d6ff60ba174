# No loggers (metrics.json and the progress bar remain).
{}
