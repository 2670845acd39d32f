"""The paper's studies with its settings, each writing a figure or a table and keeping every Result.

    python examples/paper_studies.py [samples] [schedule] [estimator] [baselines] [--seeds 10]
        [--out rs_ocp_out/studies] [--workers N]

Without names it runs all four. They are resumable: a Result already saved under OUT/runs/ is loaded, not
solved again, so an interrupted run picks up where it stopped and a figure is redrawn in seconds. The same
studies are ``rs-ocp study NAME``.
"""

import argparse

from rs_ocp.studies import STUDIES


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("studies", nargs="*", choices=[[], *STUDIES], default=list(STUDIES))
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--out", default="rs_ocp_out/studies")
    parser.add_argument("--workers", type=int, default=1, help="local processes running the runs")
    args = parser.parse_args()
    for name in args.studies or list(STUDIES):
        print(f"== study {name}")
        STUDIES[name](args.out, seeds=args.seeds, workers=args.workers)


if __name__ == "__main__":
    main()
