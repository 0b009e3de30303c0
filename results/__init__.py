"""Results toolkit: the paper's figures and tables from the tensorboard logs of any agent's runs.

    python -m results report runs/sweeps/rq2_sharing --group-by sharing   # curves, table, RQ2/RQ3 figures
    python -m results tsne runs/<run> --agent td3_gpt.py --out tsne.png   # t-SNE of h_t, coloured by action

It reads only tensorboard event files (never wandb). `python -m results --help` lists the commands.
"""
