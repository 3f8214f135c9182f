from tdcr.cli.main import main

raise SystemExit(main())
