# metrics.csv in the run directory only (gcl.logging.LoggerConfig's default backend).
