# GCL w/o task (paper Sec. IV-C): the task latent in the teacher's state is replaced by
# xi ~ N(0, I), drawn afresh for every task played.
defaults:
  - gcl
  - _self_
name: gcl_wo_task
teacher:
  task_in_state: noise
