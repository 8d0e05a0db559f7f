"""The wheeled family: feedback-linearized MPC (with potential fields) and the nonlinear MPC baseline."""
