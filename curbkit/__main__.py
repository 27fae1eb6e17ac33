from curbkit.cli import main

raise SystemExit(main())
