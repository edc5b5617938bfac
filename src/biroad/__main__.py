from biroad.cli.main import main

raise SystemExit(main())
