"""The task definitions a policy is rolled out in: one subpackage per task (env, observation
layout, metrics)."""
