"""A LeRobot policy served over the openpi websocket protocol, so that `embodirsi eval
--policy ws://...`, monitored rollouts with corrections and the supervisor's
`[eval] policy_server` drive it as they drive an openpi server.

    python -m embodirsi.lerobot --checkpoint outputs/train/act/checkpoints/last/pretrained_model \\
        --addr 127.0.0.1:8000

The checkpoint is a `lerobot-train` output's `pretrained_model` folder (the policy's
config and weights, and the pre- and post-processor pipelines with the dataset's
normalization). Each observation becomes LeRobot's batch: `observation.state` (1, 14)
float32, `observation.images.<camera>` (1, 3, H, W) float32 in [0, 1] for the cameras the
policy was trained on (`embodirsi dataset export` writes ALOHA's names at 224 px, the size
an openpi client sends), and `task`, the instruction. The reply is the policy's whole
action chunk, unnormalized, (H, 14): `predict_action_chunk` where the policy has it (ACT,
diffusion, pi0), else one `select_action` step. LeRobot and torch are the caller's to
install (`pip install lerobot`); this package does not depend on them.
"""

import argparse
import sys

import numpy as np

from ._embodirsi import serve_websocket

# The robot's joint count (ALOHA: two 6-DoF arms and a gripper each).
DOF = 14


def load(checkpoint, device="cpu"):
    """The policy in `checkpoint` and its pre- and post-processors, on `device`."""
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors

    config = PreTrainedConfig.from_pretrained(checkpoint)
    config.device = device
    policy = get_policy_class(config.type).from_pretrained(checkpoint, config=config)
    policy.eval()
    pre, post = make_pre_post_processors(
        config,
        pretrained_path=checkpoint,
        preprocessor_overrides={"device_processor": {"device": device}},
    )
    return policy, pre, post


def image_features(policy):
    """The camera names the policy reads, from its `observation.images.*` inputs."""
    prefix = "observation.images."
    return [k[len(prefix):] for k in policy.config.input_features if k.startswith(prefix)]


def as_callable(policy, pre, post):
    """`policy` as the callable `embodirsi.serve_websocket` serves: observation dict in,
    (H, 14) float32 joint targets out."""
    import torch

    cameras = image_features(policy)
    state_dim = policy.config.input_features["observation.state"].shape[0]
    action_dim = policy.config.output_features["action"].shape[0]
    if state_dim != DOF or action_dim != DOF:
        raise ValueError(f"the policy's state and action have {state_dim} and {action_dim} values, the robot {DOF}")
    chunked = hasattr(policy, "predict_action_chunk")

    def infer(obs):
        missing = [c for c in cameras if c not in obs["images"]]
        if missing:
            raise ValueError(f"the observation has no {missing} (it has {sorted(obs['images'])})")
        batch = {"observation.state": torch.from_numpy(np.asarray(obs["state"], np.float32)).unsqueeze(0)}
        for c in cameras:
            hwc = torch.from_numpy(np.ascontiguousarray(obs["images"][c]))
            batch[f"observation.images.{c}"] = hwc.permute(2, 0, 1).float().div(255.0).unsqueeze(0)
        batch["task"] = [obs["prompt"]]
        batch = pre(batch)
        with torch.inference_mode():
            actions = policy.predict_action_chunk(batch) if chunked else policy.select_action(batch)
        actions = post(actions)
        out = actions.to("cpu").numpy().astype(np.float32)
        return out.reshape(-1, DOF)

    return infer


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m embodirsi.lerobot", description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", required=True, help="a lerobot-train pretrained_model folder")
    p.add_argument("--addr", default="127.0.0.1:8000", help="HOST:PORT to serve on (loopback unless on purpose)")
    p.add_argument("--device", default="cpu", help="torch device (cpu, cuda, mps)")
    p.add_argument("--max-requests", type=int, default=None, help="stop after this many inferences")
    args = p.parse_args(argv)
    policy, pre, post = load(args.checkpoint, args.device)
    print(
        f"serving the LeRobot {policy.config.type} policy of {args.checkpoint} on ws://{args.addr} "
        f"(cameras {image_features(policy)})",
        file=sys.stderr,
        flush=True,
    )
    served = serve_websocket(args.addr, as_callable(policy, pre, post), max_requests=args.max_requests)
    print(f"served {served} inferences", file=sys.stderr)


if __name__ == "__main__":
    main()
