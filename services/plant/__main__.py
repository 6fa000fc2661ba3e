from services.plant.service import main

main()
