"""Records and their analyses: the upload's form, the upload's way to its stored row, the analysis
job, the rows and their derived data, calibration baselines and re-analysis."""
