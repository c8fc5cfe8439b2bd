"""The UGV experiments of the paper (Karnchanachari et al., L4DC 2020): they use both ``sb3_dvmpc`` and ``ugv_envs``.

``python -m ugv_experiments <experiment> [--seeds K] [--quick] [--out DIR]``; see :mod:`ugv_experiments.__main__`.
"""
