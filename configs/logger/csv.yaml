# metrics.csv in the run directory only.
backend: csv
