# GCL w/o real (paper Sec. IV-C): no grounding in real tasks, every task is the teacher's.
defaults:
  - gcl
  - _self_
name: gcl_wo_real
epsilon: 0.0
