"""SeqDiffuser (SeqGrasp's generator + a motion planner): a conditional diffusion model over
grasps on privileged full object clouds, candidates ranked by MuJoCo checks, an OMPL RRTConnect
arm path, then the scripted approach, closure and lift."""
