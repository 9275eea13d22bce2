# Manual CL (paper Sec. IV-B): the real training tasks sorted by shortest path length,
# drawn uniformly from an easy-to-hard window whose upper end grows linearly with training
# progress from start_fraction to end_fraction of the sorted list (lower end fixed at the easiest).
name: manual_cl
sampler: ordered
antagonist: false
ordered:
  start_fraction: 0.2
  end_fraction: 1.0
log:
  path_length_sample: 16
