"""Policies this toolkit did not train: Stable-Baselines3 models on Gymnasium environments.

- `sb3_zip`: an SB3 model zip read without unpickling anything: the policy's tensors through
  torch's weights-only loader, the layout from the tensors' names and shapes, plain settings
  from the zip's JSON (`ForeignPolicy`);
- `vecnormalize`: SB3 VecNormalize statistics read from its pickle by an inert opcode walk
  (nothing is imported or called);
- `gym_env`: the environment by registered id or `module:factory`, its checks (Box spaces that
  match the model), per-step reward ranges known by id, and batched episodes under an attack;
- `attacks`: the observation attacks of agents.obs_attacks (random, MAD, critic, Robust Sarsa,
  the learned optimal adversary) at each budget, and the strongest;
- `lipschitz_brackets`: ℓ2 Lipschitz brackets of the rebuilt actor and critic;
- `monitor`: the TD-gap monitor with the model's own critic, calibrated and measured;
- `report`: the report sections that carry over to such a policy;
- `commands`: the evaluate / attack / report / monitor forms of the CLI.
"""
