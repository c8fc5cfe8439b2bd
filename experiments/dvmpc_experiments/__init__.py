"""The UGV experiments of the paper (Karnchanachari et al., L4DC 2020): they use both ``sb3_dvmpc`` and ``ugv_envs``.

``python -m dvmpc_experiments <experiment> [--seeds K] [--quick] [--out DIR]``; see :mod:`dvmpc_experiments.__main__`.
"""
