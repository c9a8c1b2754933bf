"""SeqGrasp-v0: sequential multi-object dexterous grasping with a Franka Panda and an Allegro hand."""
