site_name: pg_torchrl
site_description: Policy-gradient algorithms as TorchRL components
repo_url: https://github.com/pg-torchrl/pg_torchrl
docs_dir: docs
site_dir: site
strict: true
# links to the repository's own files (configs/, tutorials/, ...) lie outside docs/: tests/test_docs_site.py
# checks that every relative link resolves to a file of the repository instead
validation:
  links: {not_found: info, unrecognized_links: info}
theme:
  name: material
  features: [navigation.sections, content.code.copy]
markdown_extensions:
  - admonition
  - tables
  - toc: {permalink: true}
  - pymdownx.superfences
  - pymdownx.arithmatex: {generic: true}
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            docstring_options: {warn_unknown_params: false, warn_missing_types: false}
            show_source: true
            show_root_heading: true
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            filters: ["!^_"]
            merge_init_into_class: true
nav:
  - Home: index.md
  - Architecture: architecture.md
  - Testing a loss: testing.md
  - Results:
      - REINFORCE, reward-to-go vs full return: reinforce_reward_to_go.md
      - A2C, the n-step trade-off: a2c_n_step.md
      - TRPO on MountainCar: trpo_mountaincar.md
      - PPO on MountainCar: ppo_mountaincar.md
      - The seed's claims: seed_claims.md
      - Benchmarks: benchmarks.md
      - Closing the gap: closing_the_gap.md
  - API reference:
      - Return kernels and estimators: api/value.md
      - Losses: api/objectives.md
      - Trust region: api/optim.md
      - Update rules: api/updates.md
      - Models and data: api/models.md
      - Envs: api/envs.md
      - Test tools: api/testing.md
      - Application: api/app.md
