# GCL w/o performance (paper Sec. IV-C): the student's return in the teacher's state is
# replaced by eta ~ U(0, 1), drawn afresh for every task played.
defaults:
  - gcl
  - _self_
name: gcl_wo_perf
teacher:
  perf_in_state: noise
