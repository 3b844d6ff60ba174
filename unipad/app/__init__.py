"""The application: run assembly, stages, the tools' shared command line, evaluation and prediction."""
