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

concurrency:
  group: pages
  cancel-in-progress: true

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
          .venv/bin/pip install --extra-index-url https://download.pytorch.org/whl/cpu -e .
      - name: Cache the runs and the dataset
        uses: actions/cache@v4
        with:
          path: |
            runs
            datasets
          key: runs-${{ hashFiles('thesis_rl/**/*.py') }}
          restore-keys: runs-
      - name: Regenerate every figure (profile quick)
        run: .venv/bin/thesis-rl figures --profile quick --quiet
      - name: Build the book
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
