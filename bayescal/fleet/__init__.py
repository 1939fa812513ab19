"""A fleet of builds: batch calibration on Dask, the archive, fleet summaries and history."""
