# GCL (paper Sec. III, Algorithm 1): a PPO teacher proposes task latents z, the VAE
# decoder G (trained on the real training split) turns them into tasks; with probability
# epsilon a slot plays a real training task instead (grounding). The teacher's reward is
# the flexible regret between the antagonist and the student on the task it proposed.
# The teacher's defaults (paper Table I: PPO lr 1e-4, 10 epochs) are gcl.teacher.TeacherConfig's;
# every key: gcl/curriculum/methods.py (MethodConfig) and docs/gcl.md.
name: gcl
sampler: teacher
antagonist: true
# The paper leaves epsilon's value open (eq. 2: epsilon in [0, 1] "controls the balance between
# real and simulated tasks"); 0.5 gives both sources equal share.
epsilon: 0.5
teacher:
  return_scale: 10.0        # student returns are O(10) on BARN; keep the observation O(1)
