# @package _global_
# Behaviour cloning alone (§5.1, MSE eq 4.13): the BC-trained actor is evaluated, no RL.
method_name: bc
potential: {kind: none}
bc: {only: true}
