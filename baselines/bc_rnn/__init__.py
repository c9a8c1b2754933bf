"""BC-RNN (Mandlekar et al. 2021, robomimic): the paper's recurrent behaviour-cloning baseline."""
