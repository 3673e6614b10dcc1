"""The certified maximal inter-transmission interval tau_max(w_hat) (taumax): constant, MATI and
LMI providers, each bound re-verifiable with numpy."""
