# Manual CL (paper Sec. IV-B): the real training tasks sorted by shortest path length,
# drawn uniformly from an easy-to-hard window whose upper end grows linearly with training
# progress from method.ordered.start_fraction to end_fraction of the sorted list (lower end
# fixed at the easiest; defaults: gcl.curriculum.methods.OrderedWindowConfig).
name: manual_cl
sampler: ordered
