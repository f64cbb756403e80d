"""The paper's controller (EKF + PID + SQP force allocation, stable islands, open loop).

Fills in with the baseline issue.  Note: the top-level name ``baselines`` can
clash with unrelated PyPI packages of the same name (e.g. OpenAI's); install
eddy-gym in its own virtual environment.
"""
