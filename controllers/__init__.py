"""The paper's controllers (MPC-NO, MPC-NPLn, MPC-NPLa, CTC-PID, CTC-PID2dof); no MuJoCo here."""
