# Publish the book: regenerate every figure (profile quick), build the HTML book from the executed
# chapters, and deploy its folder to GitHub Pages. Every step is a command the test suite also runs
# (at profile smoke): `thesis-rl figures` and `thesis-rl book`.
name: book

on:
  push:
    branches: [main]
  workflow_dispatch:

permissions:
  contents: read
  pages: write
  id-token: write

# A build in progress finishes (a cold one trains for over an hour); a newer push queues behind it.
concurrency:
  group: pages
  cancel-in-progress: false

jobs:
  build:
    runs-on: ubuntu-latest
    timeout-minutes: 180
    steps:
      - uses: actions/checkout@v4
      - uses: actions/setup-python@v5
        with:
          python-version: "3.11"
      - name: Install
        run: |
          python -m venv .venv
          .venv/bin/pip install -e .
      # Runs are cached by their config's hash, which does not see a change of the code that trains
      # them: the cache is keyed on the code and the pinned dependencies, and a key that differs
      # starts cold (no fallback to runs made by other code).
      - name: Restore the runs and the dataset
        id: restore
        uses: actions/cache/restore@v4
        with:
          path: |
            runs
            datasets
          key: runs-${{ hashFiles('thesis_rl/**/*.py', 'pyproject.toml') }}
      - name: Regenerate every figure (profile quick)
        timeout-minutes: 150  # below the job's limit, so that the runs are saved on a time-out too
        run: .venv/bin/thesis-rl figures --profile quick --quiet --workers "$(nproc)"
      # Saved whether or not the build succeeded, so that a cold build that fails or times out
      # keeps the runs it finished (they resume or are reused next time).
      - name: Save the runs and the dataset
        if: always() && steps.restore.outputs.cache-hit != 'true'
        uses: actions/cache/save@v4
        with:
          path: |
            runs
            datasets
          key: ${{ steps.restore.outputs.cache-primary-key }}
      - name: Build the book
        env:
          THESIS_RL_REPOSITORY_URL: ${{ github.server_url }}/${{ github.repository }}  # launch buttons
          THESIS_RL_REPOSITORY_BRANCH: ${{ github.ref_name }}
        run: .venv/bin/thesis-rl book --profile quick --out site
      - uses: actions/upload-pages-artifact@v3
        with:
          path: site

  deploy:
    needs: build
    runs-on: ubuntu-latest
    environment:
      name: github-pages
      url: ${{ steps.deployment.outputs.page_url }}
    steps:
      - id: deployment
        uses: actions/deploy-pages@v4
